# The documentation site: pip install -e ".[test]" brings mkdocs-material and mkdocstrings, then
#   mkdocs build --strict      (into site/)      or      mkdocs serve      (http://127.0.0.1:8000)
# docs/gen_reference.py (a hook) generates the reference pages for commands, configuration and protocol at every build.
site_name: dsa-mj
site_description: MuJoCo testbed of a low-stiffness dual stage actuator positioning to nanometres over 100 mm
docs_dir: docs
site_dir: site
exclude_docs: |
  *.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
hooks:
  - docs/gen_reference.py
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            show_root_heading: true
            members_order: source
            docstring_style: sphinx
            filters: ["!^_"]
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Manual:
      - Running experiments: manual/running.md
      - Recordings and the viewer: manual/recordings.md
      - The simulated rig: manual/simulated-rig.md
      - The control system: manual/control.md
      - Reproduction: manual/reproduction.md
      - Sweeps: manual/sweeps.md
      - The fastest move: manual/fastest-move.md
      - Calibration and the digital twin: manual/calibration.md
      - Learning from repetition: manual/learning.md
      - Stopping and failures: manual/stopping.md
      - Your controller: your-controller.md
      - Compiled controllers: compiled-controller.md
      - Hardware mode: hardware.md
  - Reference:
      - Commands: reference/commands.md
      - result.json: reference/result-json.md
      - The configuration: reference/configuration.md
      - The frame protocol: reference/protocol.md
      - API: reference/api.md
  - Measured figures: measured.md
  - Design notes: design.md
