"""Desktop app: time from "handle dragged" to "overlay and skirting line on screen".

    python benchmarks/bench_app_resolve.py [DATASET]

Opens a real 2464x1028 pair in the app (offscreen), registers it with the
``sparse`` preset in the app's worker, then drags handles like a user does and
times, through the real window:

* **drag** (the bar: under 150 ms): one mouse-move of a dragged handle's after
  end -> warm-started ARAP re-solve, display-resolution dense map, warped after
  photo, removed wool and skirting line -> overlay image and line set on the
  views and the views repainted. Median over 20 drags of random handles.
* **continuous drag**: 8 mouse-moves 16 ms apart (a 60 Hz drag); the worker
  drops the stale requests, so the time is from the last move to the screen.
* **release**: the full-resolution solve to the configured tolerance, full
  dense map, removed mask and line (runs in the background after the drag).
* **before-end drag / add a handle**: the solver is rebuilt on the same mesh
  (``build_arap_solver``) and warm-started.
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
# as woolview.app.main() does: one BLAS thread (see woolview.app.limit_blas_threads)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
from _common import dataset_path, machine  # noqa: E402

from woolview.io import discover_dataset  # noqa: E402


def main() -> None:
    from PySide6.QtCore import QEventLoop, QTimer
    from PySide6.QtWidgets import QApplication

    from woolview.app import commands as cmd
    from woolview.app.main_window import MainWindow
    from woolview.core.config import preset
    from woolview.core.tables import MatchRow

    app = QApplication.instance() or QApplication([])
    pairs = discover_dataset(dataset_path(sys.argv[1] if len(sys.argv) > 1 else None))
    dp = pairs[0]
    # recent projects and recovery files of this run go to a throw-away folder
    os.environ.setdefault("WOOLVIEW_STATE_DIR", tempfile.mkdtemp(prefix="woolview-bench-"))
    w = MainWindow(confirm=False, autosave_seconds=3600)
    w.resize(1600, 980)
    w.show()
    w.open_pair(dp.before, dp.after, name=dp.name)
    m, tools = w.model, w.tools

    def pump_until(cond, timeout: float = 120.0) -> None:
        """Run the Qt event loop (idle, as in the app) until ``cond()`` holds."""
        loop = QEventLoop()
        timer = QTimer()
        timer.setInterval(1)
        timer.timeout.connect(lambda: cond() and loop.quit())
        deadline = time.perf_counter() + timeout
        while not cond():
            timer.start()
            QTimer.singleShot(int(1000 * timeout), loop.quit)
            loop.exec()
            timer.stop()
            if time.perf_counter() > deadline:
                raise SystemExit("timed out waiting for the app")

    done: list[str] = []
    w.runFinished.connect(done.append)
    t = time.perf_counter()
    w.start_run(preset("sparse"))
    pump_until(lambda: done)
    run_s = time.perf_counter() - t
    pump_until(lambda: not w.tasks.in_flight())  # marker detection
    pump_until(lambda: m.output is not None and m.solve_idle)

    shown: list = []
    w.displayUpdated.connect(shown.append)

    def repaint() -> None:
        for v in (w.overlay_view, w.before_view):
            v.graphics.viewport().repaint()

    def wait_display(preview: bool) -> object:
        gen = m._generation
        pump_until(lambda: shown and shown[-1].generation == gen and shown[-1].preview == preview)
        repaint()
        return shown[-1]

    def wait_final() -> None:
        pump_until(lambda: m.output is not None and not m.output.preview
                   and m.output.generation == m._generation and m.solve_idle)

    rng = np.random.default_rng(0)
    t_drag, t_release, t_cont, t_rebuild, t_add, t_main = [], [], [], [], [], []
    parts: dict[str, list[float]] = {}
    iters = []
    handles = m.matches.handle_index()
    for _ in range(20):
        i = int(rng.choice(handles))
        x, y = m.matches.position(i, "after")
        tools.drag_begin("after", x, y, 1.0)
        dx, dy = rng.uniform(-30, 30, 2)
        t = time.perf_counter()
        tools.drag_move("after", x + dx, y + dy)
        out = wait_display(preview=True)
        t_drag.append(time.perf_counter() - t)
        t_main.append(time.perf_counter() - out.finished_at)
        iters.append(out.iterations)
        for k, v in out.seconds.items():
            parts.setdefault(k, []).append(v)
        t = time.perf_counter()
        tools.drag_end("after", x + dx, y + dy)
        wait_final()
        repaint()
        t_release.append(time.perf_counter() - t)

    for _ in range(5):
        i = int(rng.choice(handles))
        x, y = m.matches.position(i, "after")
        tools.drag_begin("after", x, y, 1.0)
        for k in range(8):
            tools.drag_move("after", x + 2 * k, y + k)
            t_next = time.perf_counter() + 0.016
            while time.perf_counter() < t_next:
                app.processEvents()
        t = time.perf_counter()
        wait_display(preview=True)
        t_cont.append(time.perf_counter() - t)
        tools.drag_end("after", x + 14, y + 7)
        wait_final()

    for _ in range(5):
        i = int(rng.choice(handles))
        x, y = m.matches.position(i, "before")
        tools.drag_begin("before", x, y, 1.0)
        t = time.perf_counter()
        tools.drag_move("before", x + 6, y + 4)
        wait_display(preview=True)
        t_rebuild.append(time.perf_counter() - t)
        tools.drag_end("before", x + 6, y + 4)
        wait_final()

    for _ in range(5):
        bx, by = m.matches.position(int(rng.choice(handles)), "before")
        q = m.result.deformation.transform(np.array([[bx + 5, by + 5]]))[0]
        t = time.perf_counter()
        m.undo.push(cmd.AddMatch(m, MatchRow((bx + 5, by + 5), (q[0] + 8, q[1]))))
        wait_final()
        repaint()
        t_add.append(time.perf_counter() - t)

    def ms(v: list[float]) -> str:
        return (f"median {1000 * statistics.median(v):6.1f} ms, p90 "
                f"{1000 * float(np.percentile(v, 90)):6.1f} ms, max {1000 * max(v):6.1f} ms")

    h, wd = m.session.shape
    eng = m.engine
    print(f"machine: {machine()}")
    print(f"pair {dp.name} {wd}x{h}, {len(m.matches)} matches, {len(handles)} handles, "
          f"mesh {m.result.deformation.mesh.n_vertices} vertices; display at 1/{eng.scale} "
          f"resolution; registration run in the app worker {run_s:.2f} s")
    print(f"drag -> overlay + skirting line on screen ({len(t_drag)} drags): {ms(t_drag)}"
          f"  [bar: under 150 ms]")
    print("  of which, in the worker: " + ", ".join(
        f"{k} {1000 * statistics.median(v):.1f}" for k, v in parts.items())
        + f" ms (median); {statistics.median(iters):.0f} warm-started iterations")
    print(f"  and in the UI thread (signal, images and line set, repaint): {ms(t_main)}")
    print(f"continuous 60 Hz drag, last move -> screen: {ms(t_cont)}")
    print(f"release -> full-resolution result on screen: {ms(t_release)}")
    print(f"drag of a before end (solver rebuilt) -> screen: {ms(t_rebuild)}")
    print(f"add a handle -> full-resolution result on screen: {ms(t_add)}")
    w.close()


if __name__ == "__main__":
    main()
