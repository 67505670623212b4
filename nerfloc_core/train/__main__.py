"""``python -m nerfloc_core.train``: ``nerfloc train`` (:func:`nerfloc_core.cli.train.main`)."""

from nerfloc_core.cli.train import main

main()
