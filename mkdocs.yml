site_name: gearshift
site_description: >-
  A Gymnasium environment of an engine-controlled gearshift of a diesel-electric truck with
  driveline backlash, and the optimal-control solution of the same problem as its yardstick.
repo_name: gearshift
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
# docs/results links the repository's results/ so that pages show the shipped figures;
# the solution files and models there are data, not pages
exclude_docs: |
  results/**/*.npz
  results/**/*.json
  results/**/*.zip
  results/**/*.csv
  results/**/*.pkl
  results/*.md
  results/**/*.md
  results/agents/
nav:
  - Home: index.md
  - The environment: environment.md
  - The model: model.md
  - Parameters: parameters.md
  - Numerics: numerics.md
  - Optimal control: optimal-control.md
  - "Shift families": families.md
  - "J*: multistart": jstar.md
  - "Results: the paper reproduced": results.md
  - Agents and the protocol: agents.md
  - The JAX twin: twin.md
  - "The OCP as teacher": teacher.md
  - Speed: benchmarks.md
  - Sweeps on Ray: sweeps.md
  - Caches under faults: robustness.md
  - Architecture: architecture.md
  - Decisions: decisions.md
