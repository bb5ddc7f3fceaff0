"""How tests/data/mpc_step_golden.json was written: the MPC step of commit ea7473e (its NumPy arithmetic,
before controllers/mpc/step_kernels.py), run from a checkout of that commit with this repository's
tests/test_mpc_step.py beside it (``PYTHONPATH=CHECKOUT python tests/data/make_mpc_step_golden.py OUT``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from test_mpc_step import golden_flights

from studies.bench_controllers import blas_threads

if __name__ == "__main__":
    with blas_threads(1):
        data = golden_flights()
    Path(sys.argv[1]).write_text(json.dumps(data, separators=(",", ":")))
    print(f"wrote {sys.argv[1]}: {len(data)} flights")  # noqa: T201
