# The documentation site: `pip install '.[docs]' && mkdocs build --strict` (.ci/run builds it
# before the tests). A new page: docs/development.md, "Adding a documentation page".
site_name: pneubench
site_description: A virtual CAN bench for a pneumatic position controller
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  font: false            # no web fonts: the site reads offline
  features:
    - navigation.sections
    - navigation.top
    - toc.follow
    - search.highlight

plugins:
  - search
  - offline              # search and links work from file:// too

validation:
  nav:
    omitted_files: info  # a page not yet in the nav still builds (link it from index.md)
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    absolute_links: warn
    unrecognized_links: warn
    anchors: warn        # a link to a heading that is not there fails the build

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Running the bench:
      - In lock-step: running.md
      - Across processes and on real buses: processes.md
      - Real time on a busy machine: realtime.md
      - On a Linux machine with SocketCAN: socketcan.md
      - The live bench in a browser: live.md
      - Frames and the tick: frames.md
      - Scenarios: scenarios.md
  - Reading results:
      - metrics.json, events, verdicts: results.md
      - Events and what makes a run not clean: events.md
      - Verdicts and what a scenario expects: expectations.md
      - Exporting signals (CSV, MATLAB, Parquet): export.md
      - Beside the paper: paper.md
  - Calibration (XCP, A2L, NVM): xcp.md
  - Measurement (XCP DAQ, MF4): measurement.md
  - Studies:
      - Tuning and sweeps: tuning.md
      - Comparing controllers: compare.md
      - The learning ILC: learning.md
      - Identification and design: identification.md
  - Faults and hostile input: faults.md
  - Testing your firmware on the bench: benchtests.md
  - Firmware:
      - The firmware model: firmware.md
      - The firmware in C: firmware_c.md
  - Plant:
      - The plant model: plant.md
      - Modelling notes: modelling.md
  - Speed and benchmarks: speed.md
  - Engines (kernel and bus): engines.md
  - Architecture: architecture.md
  - Development: development.md
