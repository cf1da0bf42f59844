"""The paper's experiments (its Figs. 3–6, 8–12): figure definitions, a resumable parallel
runner, statistics, plots and the docs/RESULTS.md report. ``python -m experiments --help``."""
