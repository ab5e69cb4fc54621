# The gold-judged LM experiment of docs/results/lm.md, design A: two samples a prompt (each
# response in one pair), 200 training prompts, 3 epochs; the runs of
# docs/results/lm/two-samples/results.jsonl. About 1 hour on a 2-core CPU (--workers 1).
name: lm-two-samples
pipeline: sentiment
retries: 1
base: {samples: 2, train_prompts: 200, eval_prompts: 200, epochs: 3.0}
grids:
  - spec: ["dpo:0.0:0", "dpo:0.3:0", "r3m:0.3:0", "r3m:0.3:0:0.7"]
