"""The science commands' command lines: ``nerfloc localise | track | train | render | likelihood-study``.

Each module holds one command: ``parser()`` builds its flags from this package alone (no torch:
``--help`` answers at once), ``main(argv)`` parses them and imports the science it runs.
:mod:`.flags` makes the flags of a settings model's fields; the top-level ``nerfloc`` command
that names every subcommand, these and the orchestrator's, is :mod:`orchestrator.cli`.
"""
