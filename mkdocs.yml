# The manual: `pip install -e ".[docs]"`, then `mkdocs serve` (or `mkdocs build --strict`, as CI does:
# a broken link between pages fails the build).
site_name: udit
site_description: A PyTorch Lightning trainer for diffusion policies in robot manipulation, built around the U-DiT Policy
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
markdown_extensions: [tables, admonition, toc]
validation:
  omitted_files: info
  absolute_links: warn
  unrecognized_links: info  # a folder (results/), which GitHub lists
  anchors: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Data: data.md
  - Training and configs: configs.md
  - The registry and plugins: registry.md
  - Evaluation and robustness: evaluation.md
  - Grids and the study: study.md
  - Export, serving and the client: serving.md
  - Speed and benchmarks: speed.md
  - GPU and clusters: clusters.md
  - Troubleshooting: troubleshooting.md
  - Code layout: layout.md
  - Results:
      - The study: results.md
      - "Sampling steps: Lift": sampling/lift_steps.md
      - "Sampling steps: Can": sampling/can_steps.md
