"""Desktop app: time from "handle dragged" to "overlay and skirting line on screen".

    python benchmarks/bench_app_resolve.py [DATASET] [--pair fleece00/00] [--drags 20]

Opens a real pair in the app (offscreen; fleece00/00 is 2464x1028), registers it
with the ``sparse`` preset in the app's worker, switches to Move points mode and
drags handles with real mouse events on the after view (``QTest`` press, moves,
release at a handle's on-screen position), timing through the real window:

* **drag** (the bar: 100 ms median): one mouse-move of a grabbed handle ->
  warm-started ARAP re-solve, coarse dense map, warped after photo, removed
  wool and skirting line -> overlay image and line set on the views and the
  views repainted. Median over ``--drags`` drags of random handles. Measured
  twice in the same run: the preview of the app before issue 12 (2
  iterations, mapped at the display's resolution: the baseline) and the one
  it uses now (1 iteration, mapped coarser).
* **continuous drag**: 8 mouse-moves 16 ms apart (a 60 Hz drag); the worker
  drops stale requests, so the time is from the last move to the screen.
* **release**: the full-resolution solve to the configured tolerance, full
  dense map, removed mask and line (in the background after the drag).
* **before-end drag**: the solver is rebuilt on the same mesh and warm-started.
* **add a handle**: an edit that is no drag shows a preview first, then the
  full result: both times are given.
"""

from __future__ import annotations

import argparse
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

from woolview.deform import model_of  # noqa: E402
from woolview.io import discover_dataset  # noqa: E402

BAR_MS = 100.0


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dataset", nargs="?", default=None)
    ap.add_argument("--pair", default="fleece00/00", help="dataset pair name")
    ap.add_argument("--drags", type=int, default=20)
    args = ap.parse_args(argv)

    from PySide6.QtCore import QEventLoop, QPoint, Qt, QTimer
    from PySide6.QtTest import QTest
    from PySide6.QtWidgets import QApplication

    from woolview.app import commands as cmd
    from woolview.app.main_window import MainWindow
    from woolview.core.config import preset
    from woolview.core.tables import MatchRow

    app = QApplication.instance() or QApplication([])
    pairs = discover_dataset(dataset_path(args.dataset))
    dp = next((p for p in pairs if p.name == args.pair), pairs[0])
    # recent projects and recovery files of this run go to a throw-away folder
    os.environ.setdefault("WOOLVIEW_STATE_DIR", tempfile.mkdtemp(prefix="woolview-bench-"))
    w = MainWindow(confirm=False, autosave_seconds=3600)
    w.resize(1366, 768)
    w.show()
    w.open_pair(dp.before, dp.after, name=dp.name)
    m = w.model
    view = w.after_view
    vp = view.graphics.viewport()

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
    w.views.even_grid()
    app.processEvents()
    w.tools.set_mode("move")
    w.layer_panel.boxes["markers"].setChecked(False)  # a press grabs a handle, not a marker

    shown: list = []
    w.displayUpdated.connect(shown.append)

    def repaint() -> None:
        for v in (w.overlay_view, w.before_view, w.after_view):
            v.graphics.viewport().repaint()

    def wait_display(preview: bool) -> object:
        gen = m._generation
        pump_until(lambda: shown and shown[-1].generation == gen and shown[-1].preview == preview)
        repaint()
        return shown[-1]

    def wait_final() -> None:
        pump_until(lambda: m.output is not None and not m.output.preview
                   and m.output.generation == m._generation and m.solve_idle)

    def press_on(i: int, side: str = "after") -> QPoint:
        v = view if side == "after" else w.before_view
        pos = v.widget_pos(*m.matches.position(i, side))
        QTest.mousePress(v.graphics.viewport(), Qt.MouseButton.LeftButton,
                         Qt.KeyboardModifier.NoModifier, pos)
        assert w.tools.dragging and w.model.selection.kind == "match", "no handle grabbed"
        return pos

    def release(v, pos: QPoint) -> None:
        QTest.mouseRelease(v, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, pos)

    rng = np.random.default_rng(0)
    handles = m.matches.handle_index()
    r = view.vb.viewRect()
    inside = [int(i) for i in handles
              if r.left() + 40 < m.matches.after_xy[i, 0] < r.right() - 40
              and r.top() + 40 < m.matches.after_xy[i, 1] < r.bottom() - 40]

    def drags(n: int) -> dict[str, list[float]]:
        out: dict[str, list[float]] = {"drag": [], "ui": [], "release": []}
        for _ in range(n):
            i = int(rng.choice(inside))
            pos = press_on(i)
            d = QPoint(int(rng.integers(8, 25)) * int(rng.choice([-1, 1])),
                       int(rng.integers(8, 25)) * int(rng.choice([-1, 1])))
            t0 = time.perf_counter()
            QTest.mouseMove(vp, pos + d)
            o = wait_display(preview=True)
            out["drag"].append(time.perf_counter() - t0)
            out["ui"].append(time.perf_counter() - o.finished_at)
            for k, v in o.seconds.items():
                out.setdefault(f"worker {k}", []).append(v)
            out.setdefault("iterations", []).append(o.iterations)
            t0 = time.perf_counter()
            release(vp, pos + d)
            wait_final()
            repaint()
            out["release"].append(time.perf_counter() - t0)
        return out

    eng = m.engine
    new_k, new_it = eng.preview_scale, eng.preview_iterations
    eng.preview_scale, eng.preview_iterations = eng.scale, 2  # the baseline's previews
    base = drags(args.drags)
    eng.preview_scale, eng.preview_iterations = new_k, new_it
    now = drags(args.drags)

    t_cont, t_rebuild, t_add_first, t_add_full = [], [], [], []
    for _ in range(5):
        i = int(rng.choice(inside))
        pos = press_on(i)
        for k in range(1, 9):
            QTest.mouseMove(vp, pos + QPoint(2 * k + 4, k + 4))
            t_next = time.perf_counter() + 0.016
            while time.perf_counter() < t_next:
                app.processEvents()
        t0 = time.perf_counter()
        wait_display(preview=True)
        t_cont.append(time.perf_counter() - t0)
        release(vp, pos + QPoint(20, 12))
        wait_final()

    bvp = w.before_view.graphics.viewport()
    for _ in range(5):
        i = int(rng.choice(inside))
        pos = press_on(i, "before")
        t0 = time.perf_counter()
        QTest.mouseMove(bvp, pos + QPoint(7, 5))
        wait_display(preview=True)
        t_rebuild.append(time.perf_counter() - t0)
        release(bvp, pos + QPoint(7, 5))
        wait_final()

    for _ in range(5):
        bx, by = m.matches.position(int(rng.choice(inside)), "before")
        q = m.result.deformation.transform(np.array([[bx + 5, by + 5]]))[0]
        t0 = time.perf_counter()
        m.undo.push(cmd.AddMatch(m, MatchRow((bx + 5, by + 5), (q[0] + 8, q[1]))))
        wait_display(preview=True)
        t_add_first.append(time.perf_counter() - t0)
        wait_final()
        repaint()
        t_add_full.append(time.perf_counter() - t0)

    def ms(v: list[float]) -> str:
        return (f"median {1000 * statistics.median(v):6.1f} ms, p90 "
                f"{1000 * float(np.percentile(v, 90)):6.1f} ms, max {1000 * max(v):6.1f} ms")

    def med(v: list[float]) -> str:
        return f"{1000 * statistics.median(v):.1f}"

    h, wd = m.session.shape
    print(f"machine: {machine()}")
    print(f"command: python3 benchmarks/bench_app_resolve.py {' '.join(argv or sys.argv[1:])}")
    print(f"pair {dp.name} {wd}x{h}, {len(m.matches)} matches, {len(handles)} handles, "
          f"mesh {model_of(m.result.deformation).mesh.n_vertices} vertices; registration run in the "
          f"app worker {run_s:.2f} s; window 1366x768; real mouse events, Move points mode")
    print(f"drag -> overlay + skirting line on screen ({args.drags} drags each)  "
          f"[bar: {BAR_MS:.0f} ms median]")
    for label, res in ((f"before (2 iterations, preview at 1/{eng.scale}, the display's)", base),
                       (f"now    ({new_it} iteration, preview at 1/{new_k})", now)):
        verdict = "meets" if 1000 * statistics.median(res["drag"]) <= BAR_MS else "misses"
        print(f"  {label}: {ms(res['drag'])}  -> {verdict} the bar")
        parts = ", ".join(f"{key.split()[1]} {med(v)}" for key, v in res.items()
                          if key.startswith("worker"))
        print(f"      worker: {parts} ms (median); "
              f"{statistics.median(res['iterations']):.0f} warm-started iterations; "
              f"UI thread (signal, images and line set, repaint) {med(res['ui'])} ms")
    print(f"continuous 60 Hz drag, last move -> screen: {ms(t_cont)}")
    print(f"release -> full-resolution result on screen: {ms(now['release'])}")
    print(f"drag of a before end (solver rebuilt) -> screen: {ms(t_rebuild)}")
    print(f"add a handle -> preview on screen: {ms(t_add_first)}")
    print(f"add a handle -> full-resolution result on screen: {ms(t_add_full)}")
    w.close()


if __name__ == "__main__":
    main()
