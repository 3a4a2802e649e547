"""numpy's BLAS runs one thread under fastvg unless the user says otherwise (why: fastvg/__init__.py)."""

import os
import subprocess
import sys

PROBE = "import fastvg, os; print(os.environ['OPENBLAS_NUM_THREADS'])"


def _probe(**env: str) -> str:
    clean = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", PROBE], env={**clean, **env}, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_importing_fastvg_sets_one_blas_thread_and_the_users_choice_wins():
    assert _probe() == "1"
    assert _probe(OPENBLAS_NUM_THREADS="4") == "4"
