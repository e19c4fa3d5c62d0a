"""coneslam harness: tracks, the car simulator, recording, replay driving and the evaluator."""

__version__ = "0.1.0"
