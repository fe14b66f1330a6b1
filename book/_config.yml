# Jupyter Book 1.x configuration (2.x downloads its theme at build time and fails offline).
title: "pinnvs: reproducing PINN augmented-dynamics visual servoing"
author: pinnvs contributors
copyright: "2026"
only_build_toc_files: true

execute:
  execute_notebooks: cache
  # Cache: book/_build/.jupyter_cache (the default); tools/cache_key.py wipes it when the pinnvs source changes.
  cache: ""
  timeout: 1200
  allow_errors: false
  stderr_output: remove-warn

parse:
  myst_enable_extensions:
    - amsmath
    - dollarmath
    - colon_fence
    - deflist

html:
  use_repository_button: false
  use_issues_button: false
  use_edit_page_button: false
  comments:
    hypothesis: false
    utterances: false

launch_buttons:
  notebook_interface: classic
  binderhub_url: ""
  colab_url: ""
  thebe: false

latex:
  latex_documents:
    targetname: pinnvs.tex

# The bibliography (book/references.bib, listed on book/bibliography.md); cite with {cite:p}`key`.
bibtex_bibfiles:
  - references.bib

sphinx:
  # book/_ext/bibliography_refresh.py: the bibliography page follows new citations in an
  # incremental build (named in `extensions` below, which replaces jupyter-book's list).
  local_extensions:
    bibliography_refresh: _ext
  config:
    # jupyter-book's default extensions, less sphinx_thebe: it declares `const THEBE_JS_URL`
    # twice per page (its init runs on each env-before-read-docs, and myst-nb fires that twice:
    # a SyntaxError in the console) and loads thebe from unpkg.com; the book has no live kernel.
    # Plus sphinx-mathjax-offline (MathJax from _build/html) and sphinxcontrib.bibtex.
    extensions:
      - sphinx_togglebutton
      - sphinx_copybutton
      - myst_nb
      - jupyter_book
      - sphinx_comments
      - sphinx_external_toc
      - sphinx.ext.intersphinx
      - sphinx_design
      - sphinx_book_theme
      - sphinx-mathjax-offline
      - sphinxcontrib.bibtex
      - bibliography_refresh
    bibtex_reference_style: author_year
    # No script from outside _build/html: MathJax comes from sphinx-mathjax-offline, and
    # myst-nb must not add require.js / jupyter-widgets from a CDN.
    nb_ipywidgets_js: {}
    html_theme_options:
      use_download_button: false
      show_navbar_depth: 1
    suppress_warnings:
      - mystnb.unknown_mime_type
