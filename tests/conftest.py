from pathlib import Path

import numpy as np
import pytest

from smashg_torch.layout import BONES

#: the repository's root folder and the tests' fixture files, wherever a test file sits under tests/
ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "tests" / "fixtures"


def random_hand(rng: np.random.Generator, batch=(), scale=0.08) -> np.ndarray:
    """Plausible-ish random hands (..., 21, 3): knuckles spread in a plane, random bones."""
    base = np.zeros((21, 3))
    knuckles = {5: (-0.02, -0.08, 0.0), 9: (0.0, -0.082, 0.0), 13: (0.018, -0.076, 0.0), 17: (0.034, -0.068, 0.0), 1: (-0.025, -0.025, -0.01)}
    out = np.broadcast_to(base, (*batch, 21, 3)).copy()
    for p, c in BONES:
        if c in knuckles:
            out[..., c, :] = np.array(knuckles[c]) + 0.003 * rng.standard_normal((*batch, 3))
        else:
            step = rng.standard_normal((*batch, 3))
            step *= 0.03 * scale / 0.08 / np.linalg.norm(step, axis=-1, keepdims=True)
            out[..., c, :] = out[..., p, :] + step
    return out


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def run_main(main, argv, capsys):
    """Run a command's ``main(argv)`` in-process; returns (exit code, stdout, stderr)."""
    try:
        main([str(a) for a in argv])
        code = 0
    except SystemExit as exc:
        code = exc.code
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def read_message(s):
    """The pose server's next message on socket ``s`` (wire format in smashg_torch.pose.remote):
    (type, flags, id, JSON body), or None at the end of the stream."""
    import json

    from smashg_torch.pose.remote import HEADER, MAGIC

    def exactly(n):
        data = b""
        while len(data) < n:
            chunk = s.recv(n - len(data))
            if not chunk:
                return None
            data += chunk
        return data

    header = exactly(HEADER.size)
    if header is None:
        return None
    magic, _, msg_type, flags, rid, length = HEADER.unpack(header)
    assert magic == MAGIC
    body = exactly(length) if length else b""
    return msg_type, flags, rid, json.loads(body) if body else {}
