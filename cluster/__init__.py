"""The Ray backend (docs/RAY.md): the driver, its actors and their seams, beside workers/supervisor.py."""
