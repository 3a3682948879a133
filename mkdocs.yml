site_name: dpi-testbed
site_description: A physics-based 3-D sensing testbed for DPI-Mapping (UAVs that communicate with what they see)
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.suggest

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

plugins:
  - search
  - mkdocs-typer2:
      pretty: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_submodules: false
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true

nav:
  - Home: index.md
  - Tutorials:
      - The replay and the rerun viewer: tutorials/replay.md
      - Many UAVs in view (crowd): tutorials/crowd.md
      - Recorded flights (DJI logs): tutorials/recorded-flights.md
      - Regression against the reference: tutorials/regression.md
      - Training the detector: tutorials/detector.md
      - The EC study (swarm sweeps): tutorials/swarm.md
      - Attacks and faults: tutorials/attacks-faults.md
      - Making the paper's figures: tutorials/figures.md
  - Concepts:
      - Frames and conventions: concepts/conventions.md
      - The mapper step: concepts/mapper.md
      - Sensor models: concepts/sensors.md
      - The rendered world: concepts/rendering.md
      - The track filter (IMM, consistency): concepts/track-filter.md
      - Range-scale registration: concepts/range-scale.md
      - The 802.11 network model: concepts/network.md
      - Trust (beacon authentication): concepts/trust.md
      - Where the paper is wrong: concepts/paper-errata.md
  - Reference:
      - CLI: reference/cli.md
      - Sensor configuration: reference/sensors-config.md
      - Airframes and the camera: reference/airframes-camera.md
      - Output files: reference/outputs.md
      - Flight-log formats: reference/flight-logs.md
      - Wire formats: reference/wire-formats.md
      - API:
          - pipeline: reference/api/pipeline.md
          - detectors: reference/api/detectors.md
          - testbed.sim: reference/api/sim.md
          - testbed.sensing: reference/api/sensing.md
          - testbed.trust: reference/api/trust.md
          - testbed.io: reference/api/io.md
          - testbed.swarm: reference/api/swarm.md
          - testbed.experiments: reference/api/experiments.md
  - Results:
      - Replay ranging error: results/replay.md
      - Crowd (many UAVs in view): results/crowd.md
      - Detector: results/detector.md
      - Detector on real footage: results/detector-real.md
      - Pipeline studies: results/pipeline.md
      - EC study: results/swarm.md
      - Attacks and faults: results/attacks-faults.md
      - Benchmarks: results/benchmarks.md
  - Development: development.md
