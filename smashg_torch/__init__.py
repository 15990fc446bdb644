"""smashg-torch: model, analyze and synthesize hand gestures."""

__version__ = "0.1.0"

GESTURES = ("paper", "scissors", "thumbs_up", "ok", "call_me", "lets_drink")
