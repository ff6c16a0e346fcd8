# The manual: docs/*.md as a site. Built in CI with `mkdocs build --strict` (.ci/run), so a broken
# link between pages, a page left out of the nav or a docstring the API pages cannot render fails.
site_name: rdcdrc
site_description: A SITL quadrotor attitude flight controller (RDCDRC, CDRC, PID) and a ground station over MAVLink 2
docs_dir: docs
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

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            show_root_heading: false
            members_order: source
            docstring_style: sphinx
            show_signature_annotations: true

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Use:
      - Scenarios: scenarios.md
      - The TUI: tui.md
      - Scripted flights: scripting.md
      - Controllers (plug-ins): controllers.md
      - Foxglove: foxglove.md
      - Foxglove replay and layouts: foxglove-replay.md
  - Simulation:
      - The plant: plant.md
      - Failures: failures.md
      - The emulated link: link.md
      - The ground station's view of the link: link-gcs.md
      - Flights over the emulated link: link-flights.md
  - Studies:
      - Results and metrics: results.md
      - Campaigns: campaigns.md
      - Batch stepper: batch.md
      - Fair tuning: tuning.md
      - Stability margins and edges: margins.md
      - The study: study.md
  - Internals:
      - Architecture: architecture.md
      - Benchmarks: benchmarks.md
  - API:
      - protocol.results: api/protocol-results.md
      - protocol.scenario: api/protocol-scenario.md
      - gcs.script: api/gcs-script.md
      - gcs.engine.session: api/gcs-engine-session.md
      - sitl.vehicle.tick: api/sitl-vehicle-tick.md
      - sitl.control.rdcdrc: api/sitl-control-rdcdrc.md
