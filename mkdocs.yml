site_name: mjx_mppi
site_description: MPPI as preconditioned gradient descent on the free energy, rolled out with MJX
docs_dir: docs
site_dir: site
theme:
  name: mkdocs
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - User guide:
      - Tasks: guide/tasks.md
      - The planner: guide/planner.md
      - Closed loop: guide/closed_loop.md
      - Real-time control: guide/realtime.md
      - Command line: guide/cli.md
      - Recordings: guide/recordings.md
      - Backends and devices: guide/backends.md
  - Method:
      - Algorithms: algorithms.md
      - Spline knots: splines.md
      - Obstacle distances: obstacles.md
      - Robust planning: robust.md
  - Reproductions:
      - The paper's LQR figure: lqr_results.md
      - Table 1 on the Dubins scene: dubins_table.md
      - The Dubins scene: dubins_scene.md
      - Bundled scenes: scenes.md
      - Scene tuning and checks: scenes/README.md
      - Algorithms compared: algorithms_results.md
      - Spline knots: spline_table.md
      - A peer planner's scene: peer_scenes.md
      - Real-time control: realtime_results.md
  - Speed: BENCHMARKS.md
  - Tests: testing.md
  - API reference: api.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_root_heading: true
            show_root_full_path: false
            show_source: false
            docstring_style: sphinx
            heading_level: 3
            members_order: source
            filters: ["!^_"]
