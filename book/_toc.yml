# Table of contents: the book's chapters in the order of ROADMAP.md. Every part but the appendix
# is numbered (chapters, sections, figures, tables, equations). A new chapter is one line
# `- file: NN-slug` in its part (see book/CONVENTIONS.md).
format: jb-book
root: intro
parts:
  - caption: The paper's models
    numbered: true
    chapters:
      - file: 01-nominal-model
      - file: 02-interaction-matrix
      - file: 03-augmented-dynamics
  - caption: Simulation and data
    numbered: true
    chapters:
      - file: 04-simulator
      - file: 05-data-sets
  - caption: Learning and control
    numbered: true
    chapters:
      - file: 06-pinn
      - file: 07-stability
      - file: 08-nmpc
  - caption: Results
    numbered: true
    chapters:
      - file: 09-results
  - caption: Beyond the paper
    numbered: true
    chapters:
      - file: 10-model-vs-measurement
      - file: 11-using-pinnvs
  - caption: Appendix
    chapters:
      - file: appendix-errata
      - file: bibliography
