"""The one error the application layer raises for a request it cannot serve."""

from __future__ import annotations


class PipelineError(ValueError):
    """A request the pipeline cannot serve (too few frames, a Program a method does not take);
    the message says what was asked and what is available."""
