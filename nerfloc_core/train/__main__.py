"""``python -m nerfloc_core.train``: :func:`nerfloc_core.train_cli.main`."""

from nerfloc_core.train_cli import main

main()
