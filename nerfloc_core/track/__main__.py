"""``python -m nerfloc_core.track``: :func:`nerfloc_core.track_cli.main`."""

from nerfloc_core.track_cli import main

main()
