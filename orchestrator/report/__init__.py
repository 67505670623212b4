"""The pieces of `orchestrator.aggregate`: the paper's tables, figures, comparison and statistics."""
