"""A test helper (not a test module): a guideway component's outputs replayed from a saved
state, twice, for the bit-for-bit restore tests of tests/test_line.py and
tests/test_line_table.py."""

import numpy as np


def replay_twice(g, state, n_steps: int, h: float, inputs, change_at: int,
                 damping_ratio: float = 0.02):
    """The outputs of ``g`` over ``n_steps`` steps of ``h`` [s] from ``state``, computed twice
    (``set_state`` before each), its damping ratio set to ``damping_ratio`` at step
    ``change_at`` and its inputs ``inputs(t)`` before every step: two (n_steps + 1, n) arrays
    (the outputs at every step's start and after the last)."""
    runs = []
    for _ in range(2):
        g.set_state(state)
        out = []
        for k in range(n_steps):
            if k == change_at:
                g.set_parameter("damping_ratio", damping_ratio)
            g.set_inputs(inputs(g.t))
            out.append(g.output_vector().copy())
            g.do_step(g.t, h)
        out.append(g.output_vector().copy())
        runs.append(np.array(out))
    return runs
