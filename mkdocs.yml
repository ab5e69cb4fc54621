site_name: r3m
site_description: Robust reinforcement learning from corrupted human feedback (R^3M)
docs_dir: docs
site_dir: site
strict: true
# The run folders of the committed sweeps stay in the repository (the reports regenerate from
# them) but are not part of the site; the pages name them by path.
exclude_docs: |
  results/*/sweep/
  results/control/*/*/
  !results/control/*/figures/
theme:
  name: material
  features: [navigation.sections, search.highlight]
nav:
  - Home: index.md
  - Install and quick start: install.md
  - Which loss for my noise: which-loss.md
  - Guides:
      - Losses: losses.md
      - Robustness benchmark: bench.md
      - Control (PPO on a learned reward): control.md
      - Language models (R^3M-DPO): lm.md
      - Audit and data cleaning: audit.md
      - Lambda: lam.md
      - Sweeps: sweep.md
      - Tabular theory: theory.md
  - Results:
      - Robustness benchmark: results/bench.md
      - A lambda without a grid: results/lam-default.md
      - R^3M-DPO's default: results/lm-default.md
      - Lambda end to end: results/lam-e2e.md
      - Control: results/control.md
      - Audit: results/audit.md
      - The audit's default path: results/audit-default.md
      - Language models: results/lm.md
      - Tabular theory: results/bandit.md
      - Sweeps: results/sweep.md
  - Architecture: architecture.md
  - API reference:
      - Core: api/core.md
      - Control: api/control.md
      - Language models: api/lm.md
      - Audit and sweeps: api/audit.md
      - Benchmark: api/bench.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            show_source: false
            docstring_style: google
            members_order: source
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
validation:
  links:
    absolute_links: ignore
    unrecognized_links: ignore
