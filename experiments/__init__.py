"""The paper's experiments (SPEC §9): figure definitions, a resumable parallel runner, statistics,
plots and the docs/RESULTS.md report. ``python -m experiments --help``."""
