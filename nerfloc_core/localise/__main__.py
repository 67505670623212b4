"""``python -m nerfloc_core.localise``: :func:`nerfloc_core.localise_cli.main`."""

from nerfloc_core.localise_cli import main

main()
