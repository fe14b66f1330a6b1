# Table of contents: the book's chapters in the order of ROADMAP.md.
format: jb-book
root: intro
parts:
  - caption: The paper's models
    chapters:
      - file: 01-nominal-model
      - file: 02-interaction-matrix
      - file: 03-augmented-dynamics
  - caption: Simulation and data
    chapters:
      - file: 04-simulator
  - caption: Beyond the paper
    chapters:
      - file: 10-model-vs-measurement
      - file: 11-using-pinnvs
  - caption: Appendix
    chapters:
      - file: appendix-errata
