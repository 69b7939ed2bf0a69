# The documentation site: `mkdocs build --strict` (CI and tests/test_docs.py) fails on a
# broken link or anchor; docs/_hooks/reference.py generates the reference tables (command
# line, scenario keys, metric keys) from the code at build time.
site_name: Predictive bilateral teleoperation testbed
site_description: An open testbed for bilateral teleoperation under communication time delay
docs_dir: docs
site_dir: site
theme:
  name: mkdocs
exclude_docs: |
  _hooks/
hooks:
  - docs/_hooks/reference.py
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - How-to:
      - Running by hand and on two hosts: running.md
      - Arms from URDFs (Panda, iiwa, your own): arms.md
      - The 7-DOF arms end to end: arms-end-to-end.md
      - Where a 7-DOF tick's time goes: arm-performance.md
      - Clocks that disagree, and their synchronization: clocks.md
      - Sweeps on a Dask cluster: cluster.md
      - A person in the loop (browser, Foxglove, gamepad): person-in-the-loop.md
      - Delay models and traces: delay-models.md
      - Logs and Foxglove: logs.md
      - Logs of arms from URDFs (joint states, frames, the robot): arm-logs.md
      - Extending the testbed: extending.md
  - Explanation:
      - The predictors: predictors.md
      - Teleoperation schemes: schemes.md
      - Stability and passivity, what holds: passivity.md
      - Safeguards under variable delay: safeguards.md
      - The paper's experiments: experiments.md
      - Safety and security: safety.md
      - Architecture and layout: architecture.md
      - Errata and reconstructions: errata.md
  - Reference:
      - Command line: cli.md
      - Wire format: wire-format.md
      - Scenario keys: scenarios.md
      - Review and metrics: review.md
      - Benchmarks: benchmarks.md
      - Tests: testing.md
      - Mutation testing: mutation.md
      - 'Mutation: control': mutation-control.md
      - 'Mutation: schemes and bounds': mutation-schemes.md
      - 'Mutation: receive path and relay': mutation-net.md
      - 'Mutation: review': mutation-review.md
