# Choosing R^3M-DPO's default on DPO (docs/results/lm-default.md): the gold-judged sentiment
# task of docs/results/lm.md, design C (four samples a prompt, 50 training prompts, 2 epochs).
# Runs are named as in lm-sentiment (method:flip:seed[:lam][:lr=LR][:beta=B][:share=Q]).
# One torch thread a run: run it with --workers 2 on a 2-core machine (--workers 1 leaves a
# core free). The plan (design cells, candidates, rule, held-out cells) was committed before
# any of these runs; the held-out rows of the chosen form are added after the choice.
name: lm-default
pipeline: sentiment
retries: 1
base: {samples: 4, train_prompts: 50, eval_prompts: 200, epochs: 2.0, threads: 1}
grids:
  # design cells: 30% random flips, beta 0.1, seeds 0-2; every design row runs here, on one
  # machine at one thread count (lm/k4 holds earlier rows of some of these specs)
  - spec:
      - "r3m:0.3:0:beta=0.1:share=0.5"
      - "r3m:0.3:0:beta=0.1:share=0.8"
      - "r3m:0.3:0:0.2:beta=0.1"
      - "r3m:0.3:1:beta=0.1:share=0.5"
      - "r3m:0.3:1:beta=0.1:share=0.8"
      - "r3m:0.3:1:0.2:beta=0.1"
      - "r3m:0.3:2:beta=0.1:share=0.5"
      - "r3m:0.3:2:beta=0.1:share=0.8"
      - "r3m:0.3:2:0.2:beta=0.1"
      - "dpo:0.3:0:lr=0.005:beta=0.1"
      - "dpo:0.3:1:lr=0.005:beta=0.1"
      - "dpo:0.3:2:lr=0.005:beta=0.1"
      - "dpo:0.0:0:lr=0.01:beta=0.1"
      - "dpo:0.0:1:lr=0.01:beta=0.1"
      - "dpo:0.0:2:lr=0.01:beta=0.1"
      - "r3m:0.3:0:beta=0.1:share=0.2"
      - "r3m:0.3:1:beta=0.1:share=0.2"
      - "r3m:0.3:2:beta=0.1:share=0.2"
      - "r3m:0.3:0:0.1:beta=0.1"
      - "r3m:0.3:1:0.1:beta=0.1"
      - "r3m:0.3:2:0.1:beta=0.1"
  # held-out cells, seeds 5-9: the comparators (they do not depend on the choice).
  # Clean-label DPO at its tuned lr 1e-2, once per seed and beta.
  - spec:
      - "dpo:0.0:5:lr=0.01:beta=0.1"
      - "dpo:0.0:6:lr=0.01:beta=0.1"
      - "dpo:0.0:7:lr=0.01:beta=0.1"
      - "dpo:0.0:8:lr=0.01:beta=0.1"
      - "dpo:0.0:9:lr=0.01:beta=0.1"
      - "dpo:0.0:5:lr=0.01"
      - "dpo:0.0:6:lr=0.01"
      - "dpo:0.0:7:lr=0.01"
      - "dpo:0.0:8:lr=0.01"
      - "dpo:0.0:9:lr=0.01"
  - method: [dpo, ipo, rdpo]
    spec:
      - "dpo:0.3:5:beta=0.1"
      - "dpo:0.3:6:beta=0.1"
      - "dpo:0.3:7:beta=0.1"
      - "dpo:0.3:8:beta=0.1"
      - "dpo:0.3:9:beta=0.1"
      - "dpo:0.1:5:beta=0.1"
      - "dpo:0.1:6:beta=0.1"
      - "dpo:0.1:7:beta=0.1"
      - "dpo:0.1:8:beta=0.1"
      - "dpo:0.1:9:beta=0.1"
      - "dpo:0.4:5:beta=0.1"
      - "dpo:0.4:6:beta=0.1"
      - "dpo:0.4:7:beta=0.1"
      - "dpo:0.4:8:beta=0.1"
      - "dpo:0.4:9:beta=0.1"
      - "dpo:st0.25:5:beta=0.1"
      - "dpo:st0.25:6:beta=0.1"
      - "dpo:st0.25:7:beta=0.1"
      - "dpo:st0.25:8:beta=0.1"
      - "dpo:st0.25:9:beta=0.1"
      - "dpo:0.3:5"
      - "dpo:0.3:6"
      - "dpo:0.3:7"
      - "dpo:0.3:8"
      - "dpo:0.3:9"
  # the chosen default's held-out runs, added after the choice (design.md: raw lam 0.1,
  # 0.68 of the gap on the design cells), seeds 5-9 in the five held-out cells
  - spec:
      - "r3m:0.3:5:0.1:beta=0.1"
      - "r3m:0.3:6:0.1:beta=0.1"
      - "r3m:0.3:7:0.1:beta=0.1"
      - "r3m:0.3:8:0.1:beta=0.1"
      - "r3m:0.3:9:0.1:beta=0.1"
      - "r3m:0.1:5:0.1:beta=0.1"
      - "r3m:0.1:6:0.1:beta=0.1"
      - "r3m:0.1:7:0.1:beta=0.1"
      - "r3m:0.1:8:0.1:beta=0.1"
      - "r3m:0.1:9:0.1:beta=0.1"
      - "r3m:0.4:5:0.1:beta=0.1"
      - "r3m:0.4:6:0.1:beta=0.1"
      - "r3m:0.4:7:0.1:beta=0.1"
      - "r3m:0.4:8:0.1:beta=0.1"
      - "r3m:0.4:9:0.1:beta=0.1"
      - "r3m:st0.25:5:0.1:beta=0.1"
      - "r3m:st0.25:6:0.1:beta=0.1"
      - "r3m:st0.25:7:0.1:beta=0.1"
      - "r3m:st0.25:8:0.1:beta=0.1"
      - "r3m:st0.25:9:0.1:beta=0.1"
      - "r3m:0.3:5:0.1"
      - "r3m:0.3:6:0.1"
      - "r3m:0.3:7:0.1"
      - "r3m:0.3:8:0.1"
      - "r3m:0.3:9:0.1"
