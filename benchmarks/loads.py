"""Other work on the machine, started and stopped by a benchmark (issue 19): the states a timing is taken in.

- ``idle``: nothing else;
- ``busy``: a pure-Python busy loop on one core;
- ``subsim``: another process running a 300² synthesis of package-delivery-lti in a loop on every
  numba thread (what a Monte Carlo check or a second run next to this one does).
"""

from __future__ import annotations

import subprocess
import sys
import time

LOADS = ("idle", "busy", "subsim")

BUSY = "while True:\n    pass\n"
OTHER = """
import numba
from subsim import threads
from subsim.abstraction import Grid, abstract
from subsim.cases import CASES
from subsim.coupling import relation_for
from subsim.spec import to_dfa
from subsim.synthesis import synthesize
from subsim.synthesis.design import abstract_inputs
case = CASES["package-delivery-lti"]
s = case.system
inputs = abstract_inputs(s, case.input_levels, None)
rel, _ = relation_for(s, Grid(s.state_space, (300, 300)), inputs, 1, 0.1)
ab = abstract(s, (300, 300), inputs, horizon=60, n_dfa_states=3)
dfa = to_dfa(case.spec, s.atoms)
threads.set_threads(numba.config.NUMBA_NUM_THREADS)
print("ready", flush=True)
while True:
    synthesize(ab, dfa, rel, horizon=60, progress=False)
"""


def start_load(state: str):
    """Start the other work of ``state`` (None for ``idle``) and wait until it runs."""
    if state not in LOADS:
        raise ValueError(f"load must be one of {LOADS}, got {state!r}")
    if state == "idle":
        return None
    proc = subprocess.Popen([sys.executable, "-c", BUSY if state == "busy" else OTHER], stdout=subprocess.PIPE,
                            text=True)
    if state == "subsim":
        proc.stdout.readline()  # its setup is done: from here on it synthesises
    time.sleep(1.0)
    return proc


def stop_load(proc) -> None:
    """Stop what :func:`start_load` started."""
    if proc is not None:
        proc.kill()
        proc.wait()
