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


def test_one_blas_thread_for_a_block_and_back_after_it_from_any_thread():
    # in a fresh interpreter whose NumPy started BLAS with two threads; a enters first
    # and sets the limit, b enters while a holds it
    code = """
import sys
import threading
import numpy
import scipy.linalg
from threadpoolctl import threadpool_info
from woolview.core.threads import one_blas_thread

def counts():
    return sorted({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})

a_first = sys.argv[1] == "a"
a_in, b_in, first_out = threading.Event(), threading.Event(), threading.Event()
seen = {}

def a():
    with one_blas_thread():
        a_in.set()
        b_in.wait()
        if not a_first:
            first_out.wait()
        seen["a"] = counts()
    if a_first:
        first_out.set()

def b():
    a_in.wait()
    with one_blas_thread():
        b_in.set()
        if a_first:
            first_out.wait()
        seen["b"] = counts()
    if not a_first:
        first_out.set()

print(*counts())
ta, tb = threading.Thread(target=a), threading.Thread(target=b)
ta.start(); tb.start(); ta.join(); tb.join()
print(*seen["a"], *seen["b"], *counts())
with one_blas_thread():
    seen["main"] = counts()
print(*seen["main"], *counts())
"""
    clean = {k: v for k, v in os.environ.items() if k not in VARS}
    run = lambda first: fresh_python(code.replace("sys.argv[1]", repr(first)),  # noqa: E731
                                     env={**clean, "OPENBLAS_NUM_THREADS": "2"})
    # b leaves first: a still holds the limit, and gives the two threads back
    assert run("b") == ["2", "1", "1", "2", "1", "2"]
    # a leaves first: the two threads are back at once, and b's leaving keeps them;
    # a later block, here from the main thread, sets the limit again
    assert run("a") == ["2", "1", "2", "2", "1", "2"]
    # with one thread already in the environment the block changes nothing
    assert fresh_python(code.replace("sys.argv[1]", "'a'"),
                        env={**clean, "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
                        ) == ["1"] * 6


def test_register_runs_with_one_blas_thread():
    code = f"""
import numpy
from threadpoolctl import threadpool_info
from woolview.io.images import load_pair
from woolview.pipeline import register

def blas():
    return sorted({{i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}})

during = set()
register(load_pair({str(SAMPLE / "before.png")!r}, {str(SAMPLE / "after.png")!r}), "sparse",
         progress=lambda stage, fraction: during.update(blas()))
print(*blas(), "|", *sorted(during))
"""
    # during every stage one thread, and the caller's two again afterwards
    assert _run(code, OPENBLAS_NUM_THREADS="2") == ["2", "|", "1"]
