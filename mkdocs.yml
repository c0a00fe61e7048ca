site_name: rov-companion
site_description: Companion-computer autopilot service for BlueROV2/ArduSub (DOBMPC)
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - search.highlight
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            show_root_heading: false
            members_order: source
            docstring_style: sphinx
validation:
  omitted_files: warn   # a page under docs/ that the nav leaves out fails the strict build
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - Operator guide:
      - Quick start (SITL): operator/quick-start.md
      - Install (systemd, BlueOS): operator/install.md
      - Preflight: operator/preflight.md
      - Commissioning a vehicle: operator/commissioning.md
      - Flying: operator/flying.md
      - The web page: operator/web.md
      - The pilot's sticks: operator/sticks.md
      - Failure messages: operator/failures.md
      - Troubleshooting: operator/troubleshooting.md
  - Configuration reference: reference/configuration.md
  - How it works:
      - The controller: how/controller.md
      - The daemon: how/daemon.md
      - The SITL and its worlds: how/sitl.md
      - Safety model: how/safety.md
      - Architecture: how/architecture.md
  - Results:
      - Paper scenario and worlds: results/paper.md
      - Benchmark: results/benchmark.md
      - Robustness sweeps: results/sweeps.md
      - Identification: results/identification.md
      - Fault cases: results/faults.md
      - Navigation flights: results/navigation.md
  - Development: development.md
  - API:
      - MPC: api/control_mpc.md
      - Observer: api/control_observer.md
      - Controllers: api/control_controllers.md
      - Loop guard: api/control_guard.md
      - Service configuration: api/daemon_config.md
      - Trajectory files: api/trajectory_files.md
      - SITL configuration: api/sitl_config.md
