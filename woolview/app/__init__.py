"""The woolview desktop app (PySide6 + pyqtgraph).

``main(argv)`` starts it: ``woolview gui [PAIR_DIR | BEFORE AFTER | PROJECT.woolview]``;
without an argument a start page offers the sample pair and recent projects.
The window calls the library for every computation (registration, re-solves,
removed wool, skirting line, exports) and runs long work in background workers.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..core.threads import limit_blas_threads

__all__ = ["limit_blas_threads", "main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="woolview gui",
        description="Review a skirting-line registration: before/after views, overlay, "
                    "correspondence editing, marker errors, projects and exports.")
    p.add_argument("inputs", nargs="*", type=Path,
                   help="a pair folder, the before and the after photo, or a .woolview project")
    p.add_argument("--run", action="store_true", help="register the pair right after opening it")
    from ..core.config import PRESETS

    p.add_argument("--preset", default=None,
                   help=f"run settings preset ({', '.join(PRESETS)})")
    p.add_argument("--sample", action="store_true", help="open the bundled sample pair")
    return p


def main(argv: list[str] | None = None) -> int:
    """Start the app; returns the exit code (2 for bad arguments)."""
    limit_blas_threads()
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    if len(args.inputs) > 2:
        parser.print_usage(sys.stderr)
        print("woolview gui: give a pair folder, two photos, or one project", file=sys.stderr)
        return 2

    if args.preset is not None:
        from ..core.config import PRESETS

        if args.preset not in PRESETS:
            print(f"woolview gui: unknown preset {args.preset!r}; choose one of "
                  f"{', '.join(PRESETS)}", file=sys.stderr)
            return 2

    from PySide6.QtWidgets import QApplication

    from . import crash_guard
    from .main_window import MainWindow
    from .style import apply_dark_theme

    app = QApplication.instance() or QApplication(["woolview", *argv])
    app.setApplicationName("woolview")
    app.setOrganizationName("woolview")
    apply_dark_theme(app)  # type: ignore[arg-type]
    window = MainWindow()
    previous_hook = crash_guard.install(window.show_error)
    if args.preset:
        window.run_panel.preset.setCurrentText(args.preset)
    window.fit_to_screen()
    window.show()
    try:
        if args.sample:
            window.open_sample(run=True)
        elif args.inputs:
            window.open_input(args.inputs, run=args.run)
    except Exception as exc:  # noqa: BLE001 (tell the user; the window stays)
        window.show_error("Cannot open", *crash_guard.describe_unexpected(exc))
    try:
        return int(app.exec())
    finally:
        sys.excepthook = previous_hook
