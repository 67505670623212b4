"""``python -m nerfloc_core.render``: :func:`nerfloc_core.render_cli.main`."""

from nerfloc_core.render_cli import main

main()
