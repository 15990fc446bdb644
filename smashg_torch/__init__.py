"""smashg-torch: model, analyze and synthesize hand gestures."""

__version__ = "0.1.0"

GESTURES = ("paper", "scissors", "thumbs_up", "ok", "call_me", "lets_drink")

#: the models that ship with the package (registered on first use; see dynamics/)
BUILTIN_MODELS = ("krr", "rff", "gp", "node", "eflow")

#: the dynamics model every command uses when none is named: the Euclideanizing flow, stable by
#: construction (every start converges to the gesture's end; see dynamics/eflow.py) and
#: recognising by likelihood. ``krr`` is the study's reference.
DEFAULT_MODEL = "eflow"
