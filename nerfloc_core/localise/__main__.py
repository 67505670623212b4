"""``python -m nerfloc_core.localise``: ``nerfloc localise`` (:func:`nerfloc_core.cli.localise.main`)."""

from nerfloc_core.cli.localise import main

main()
