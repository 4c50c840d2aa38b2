site_name: microcosim
site_description: Component-based co-simulation of laser-driven microrobots for the wafer-scale microfactory
docs_dir: docs
exclude_docs: |
  reproduce.py
site_dir: build/site
strict: true
nav:
  - Home: index.md
  - Engine: engine.md
  - Studies (sweeps, Monte Carlo, Dask): studies.md
  - Identification: identification.md
  - Hardware in the loop: hardware.md
  - Modelling decisions: decisions.md
  - Reproducing the dissertation: reproduction.md
  - Performance: performance.md
  - API reference:
      - cosim: api/cosim.md
      - plants: api/plants.md
      - fmus: api/fmus.md
      - hw: api/hw.md
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
validation:
  links:
    not_found: warn
    absolute_links: info
    unrecognized_links: info
