"""One BLAS thread for the commands that register (woolview.core.threads)."""

import os

import pytest
from helpers import ROOT, fresh_python

SAMPLE = ROOT / "sample_data"
VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _run(code: str, **env: str) -> list[str]:
    clean = {k: v for k, v in os.environ.items() if k not in VARS}
    return fresh_python(code, env={**clean, **env})


def test_one_thread_unless_the_environment_says_otherwise():
    show = "print(*[os.environ.get(v, '-') for v in %r])" % (VARS,)
    code = "import os\nfrom woolview.core.threads import limit_blas_threads\n"
    assert _run(code + f"print(limit_blas_threads())\n{show}") == ["True", "1", "1", "1"]
    assert _run(code + f"print(limit_blas_threads())\n{show}",
                OPENBLAS_NUM_THREADS="4") == ["True", "4", "1", "1"]
    # once NumPy is loaded its BLAS has its threads: nothing is changed
    assert _run(code + f"import numpy\nprint(limit_blas_threads())\n{show}") == [
        "False", "-", "-", "-"]


@pytest.mark.parametrize("command", ["register", "demo"])
def test_register_and_demo_run_numpy_with_one_blas_thread(command, tmp_path):
    args = ([str(SAMPLE / "before.png"), str(SAMPLE / "after.png")]
            if command == "register" else [])
    code = ("import os\n"
            "from woolview import cli\n"
            "try:\n"
            f"    cli.main([{command!r}, *{args!r}, '-o', {str(tmp_path / 'out')!r}, '-q'])\n"
            "except SystemExit as exc:\n"
            "    assert not exc.code, exc.code\n"
            "import sys\n"
            "print('threads', os.environ['OPENBLAS_NUM_THREADS'], 'numpy' in sys.modules)\n")
    out = _run(code)
    # the command loaded NumPy itself, after setting the variable
    assert out[-3:] == ["threads", "1", "True"]
