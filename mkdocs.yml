site_name: rs_ocp
site_description: Optimal control of non-smooth robot dynamics by randomized smoothing
repo_url: ""
docs_dir: docs
theme:
  name: material
nav:
  - Home: index.md
  - Concepts: concepts.md
  - Problems:
      - problems/index.md
      - pendulum: problems/pendulum.md
      - pendulum-friction: problems/pendulum-friction.md
      - cartpole-friction: problems/cartpole-friction.md
      - double-pendulum-friction: problems/double-pendulum-friction.md
      - cube-lift: problems/cube-lift.md
      - cube-slide: problems/cube-slide.md
      - quadrotor-takeoff: problems/quadrotor-takeoff.md
      - solo-leg-jump: problems/solo-leg-jump.md
      - solo-leg-jump-heavy: problems/solo-leg-jump-heavy.md
      - Measurement history: problems/history.md
  - Studies: studies.md
  - Tutorials:
      - A new problem from a URDF: tutorials/new_problem.md
      - Direct vs DDP: tutorials/direct_vs_ddp.md
      - Problems as CasADi expressions: tutorials/symbolic.md
      - Constraints: tutorials/constraints.md
  - Performance: performance.md
  - Many cores and Dask: parallel.md
  - API reference: api.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 3
markdown_extensions:
  - admonition
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
  - tables
  - toc:
      permalink: true
not_in_nav: |
  results/**
