"""Fault suite (issue 11): hostile inputs through the command line and the loaders.

Every hostile input is generated here in a temporary folder; nothing big is
shipped (a "40000 x 40000 photo" is a 60-byte PNG header). Each command-line case
must exit 2 with exactly one line on stderr, starting with ``error:``, no
traceback, and leave every file that was there before (the inputs, an earlier
result) byte-for-byte as it was, an earlier result still verifying. The loader
cases (project files, dense models, result folders) must raise the module's
own error with a one-line message and leave the file as it was.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from woolview import project as pj
from woolview.cli import app
from woolview.core.config import preset
from woolview.core.errors import ConfigError, IncompleteResultError
from woolview.core.tables import MarkerTable, MatchRow, MatchTable
from woolview.dense.model import MLPWeights, load_weights, save_weights
from woolview.outputs import INCOMPLETE, MANIFEST, load_result
from woolview.project import Project, ProjectError

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_data"
runner = CliRunner()


# --------------------------------------------------------------------------- helpers


def _snapshot(root: Path) -> dict[str, str]:
    """SHA-256 of every file below ``root`` (through links), by relative path."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _pair(d: Path, folder: str = "in") -> tuple[Path, Path]:
    """Copies of the sample pair under ``d/folder``."""
    f = d / folder
    f.mkdir(parents=True, exist_ok=True)
    shutil.copy(SAMPLE / "before.png", f / "before.png")
    shutil.copy(SAMPLE / "after.png", f / "after.png")
    return f / "before.png", f / "after.png"


def _register(before: Path, after: Path, out: Path, *extra: str) -> list[str]:
    return ["register", str(before), str(after), "-o", str(out), "-q", *extra]


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _png_header(width: int, height: int) -> bytes:
    """A PNG that claims ``width`` x ``height`` (8-bit RGB) but holds a few bytes of data."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr)
            + _png_chunk(b"IDAT", zlib.compress(b"\0" * 64)) + _png_chunk(b"IEND", b""))


def _jpeg_header(width: int, height: int) -> bytes:
    app0 = b"\xff\xe0" + struct.pack(">H", 16) + b"JFIF\0\x01\x01\0\0\x01\0\x01\0\0"
    sof = b"\xff\xc0" + struct.pack(">HBHHB", 17, 8, height, width, 3) + b"\x01\x11\0\x02\x11\0\x03\x11\0"
    return b"\xff\xd8" + app0 + sof + b"\xff\xd9"


def _tiff_header(width: int, height: int, *, big_endian: bool = False, bigtiff: bool = False,
                 ifd_offset: int | None = None) -> bytes:
    o = ">" if big_endian else "<"
    mark = b"MM" if big_endian else b"II"
    if bigtiff:
        head = mark + struct.pack(o + "HHHQ", 43, 8, 0, 16 if ifd_offset is None else ifd_offset)
        entries = b"".join(struct.pack(o + "HHQQ", tag, 16, 1, v)
                           for tag, v in ((256, width), (257, height)))
        return head + struct.pack(o + "Q", 2) + entries + struct.pack(o + "Q", 0)
    head = mark + struct.pack(o + "HI", 42, 8 if ifd_offset is None else ifd_offset)
    entries = b"".join(struct.pack(o + "HHII", tag, 4, 1, v) for tag, v in ((256, width), (257, height)))
    return head + struct.pack(o + "H", 2) + entries + struct.pack(o + "I", 0)


def _image_case(data: bytes | Callable[[Path], None], name: str = "bad.png"
                ) -> Callable[[Path, Path], list[str]]:
    """A register call whose before photo is ``data`` (bytes, or a function writing the file)."""
    def make(d: Path, earlier: Path) -> list[str]:
        before, after = _pair(d)
        bad = d / "in" / name
        if callable(data):
            data(bad)
        else:
            bad.write_bytes(data)
        return _register(bad, after, d / "out")
    return make


def _config_case(overrides: dict[str, Any] | None = None, *, text: str | bytes | None = None,
                 base: str = "rigid", into_earlier: bool = True
                 ) -> Callable[[Path, Path], list[str]]:
    """A register call with ``--config`` (a preset with overrides, or raw ``text``),
    writing into a copy of an earlier result, which must stay intact."""
    def make(d: Path, earlier: Path) -> list[str]:
        before, after = _pair(d)
        cfg = d / "config.json"
        if isinstance(text, bytes):
            cfg.write_bytes(text)
        elif text is not None:
            cfg.write_text(text)
        else:
            doc = preset(base).model_dump(mode="json")
            for key, value in (overrides or {}).items():
                node = doc
                *parents, last = key.split(".")
                for p in parents:
                    node = node[p]
                node[last] = value
            cfg.write_text(json.dumps(doc))  # inf / nan become Infinity / NaN
        out = _copy_earlier(d, earlier) if into_earlier else d / "out"
        return _register(before, after, out, "--config", str(cfg))
    return make


def _config_too_large(d: Path, earlier: Path) -> list[str]:
    cfg = d / "config.json"
    with open(cfg, "wb") as fh:  # sparse: no disk used
        fh.truncate(17 << 20)
    return _register(*_pair(d), _copy_earlier(d, earlier), "--config", str(cfg))


def _copy_earlier(d: Path, earlier: Path) -> Path:
    out = d / "earlier"
    shutil.copytree(earlier, out)
    return out


def _args_case(*extra: str) -> Callable[[Path, Path], list[str]]:
    def make(d: Path, earlier: Path) -> list[str]:
        before, after = _pair(d)
        return _register(before, after, _copy_earlier(d, earlier), *extra)
    return make


def _black(path: Path) -> None:
    img = np.zeros((514, 1232, 3), np.uint8)
    img[0, 0] = 255
    cv2.imwrite(str(path), img)


def _dataset(d: Path, *, markers: bool = True, garbage: bool = False,
             incomplete_only: bool = False) -> Path:
    root = d / "dataset"
    f = root / "fleece00"
    f.mkdir(parents=True)
    if incomplete_only:
        shutil.copy(SAMPLE / "before.png", f / "00_00.png")
        return root
    for src, dst in (("before", "00_00"), ("after", "00_02")):
        if garbage:
            (f / f"{dst}.png").write_bytes(b"not a photo")
        else:
            shutil.copy(SAMPLE / f"{src}.png", f / f"{dst}.png")
        if markers:
            shutil.copy(SAMPLE / f"{src}_markers.png", f / f"{dst}_markers.png")
    return root


def _dense_model_case(meta: dict[str, Any]) -> Callable[[Path, Path], list[str]]:
    def make(d: Path, earlier: Path) -> list[str]:
        before, after = _pair(d)
        model = save_weights(d / "model.npz", _weights(meta))
        cfg = d / "config.json"
        doc = preset("dense").model_dump(mode="json")
        doc["dense"]["model_path"] = str(model)
        cfg.write_text(json.dumps(doc))
        return _register(before, after, _copy_earlier(d, earlier), "--config", str(cfg))
    return make


def _weights(meta: dict[str, Any], n_inputs: int = 6) -> MLPWeights:
    rng = np.random.default_rng(0)
    layers = [(rng.normal(0, 0.5, (8, n_inputs)).astype(np.float32), np.zeros(8, np.float32)),
              (rng.normal(0, 0.5, (2, 8)).astype(np.float32), np.zeros(2, np.float32))]
    return MLPWeights(layers, np.zeros(n_inputs, np.float32), np.ones(n_inputs, np.float32), meta)


def _deny_writes(monkeypatch: pytest.MonkeyPatch) -> None:
    import woolview.outputs as outputs

    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(outputs.tempfile, "mkstemp", refuse)


# --------------------------------------------------------------------------- the CLI table


@dataclass(frozen=True)
class Fault:
    """One hostile command line: ``make(folder, earlier_result)`` builds its inputs and
    returns the arguments; the error line must contain ``message``."""

    id: str
    make: Callable[[Path, Path], list[str]]
    message: str
    env: dict[str, str] = field(default_factory=dict)
    patch: Callable[[pytest.MonkeyPatch], None] | None = None
    writes: bool = False
    """The command did work before failing, so new files may appear (old ones stay)."""


def _case(id: str, make: Callable[[Path, Path], list[str]], message: str, **kw: Any) -> Fault:
    return Fault(id, make, message, **kw)


def _clash(d: Path, earlier: Path) -> list[str]:
    clash = d / "clash"
    clash.mkdir()
    shutil.copy(SAMPLE / "before.png", clash / "overlay.png")
    shutil.copy(SAMPLE / "after.png", clash / "removed.png")
    return _register(clash / "overlay.png", clash / "removed.png", clash)


def _clash_hardlink(d: Path, earlier: Path) -> list[str]:
    before, after = _pair(d)
    out = d / "out"
    out.mkdir()
    os.link(before, out / "matches.png")
    return _register(before, after, out)


def _clash_symlink(d: Path, earlier: Path) -> list[str]:
    """The before photo is a link to a file the run would replace."""
    before, after = _pair(d)
    out = d / "out"
    out.mkdir()
    shutil.copy(before, out / "warped_after.png")
    link = d / "in" / "link.png"
    link.symlink_to(out / "warped_after.png")
    return _register(link, after, out)


def _out_is_file(d: Path, earlier: Path) -> list[str]:
    before, after = _pair(d)
    (d / "out").write_text("a file, not a folder")
    return _register(before, after, d / "out")


def _out_below_file(d: Path, earlier: Path) -> list[str]:
    before, after = _pair(d)
    (d / "blocker").write_text("a file")
    return _register(before, after, d / "blocker" / "out")


def _out_cannot_be_made(d: Path, earlier: Path) -> list[str]:
    before, after = _pair(d)
    return _register(before, after, Path("/proc/woolview-cannot-be-made"))


def _out_not_writable(d: Path, earlier: Path) -> list[str]:
    before, after = _pair(d)
    return _register(before, after, _copy_earlier(d, earlier))


def _size_mismatch(d: Path, earlier: Path) -> list[str]:
    before, after = _pair(d)
    small = d / "in" / "small.png"
    cv2.imwrite(str(small), np.random.default_rng(0).integers(0, 255, (50, 60, 3), np.uint8))
    return _register(small, after, d / "out")


def _self_link(path: Path) -> None:
    path.symlink_to(path)


def _float_tiff(path: Path) -> None:
    cv2.imwrite(str(path), np.random.default_rng(0).random((64, 64, 3)).astype(np.float32))


def _constant(path: Path) -> None:
    cv2.imwrite(str(path), np.full((514, 1232, 3), 128, np.uint8))


def _dir_as_image(path: Path) -> None:
    path.mkdir()


def _black_pair(d: Path, earlier: Path) -> list[str]:
    _pair(d)
    _black(d / "in" / "black.png")
    return _register(d / "in" / "black.png", d / "in" / "black.png", d / "out")


def _eval_out_file(d: Path, earlier: Path) -> list[str]:
    root = _dataset(d)
    (d / "out").write_text("a file")
    return ["eval", str(root), "-o", str(d / "out"), "--methods", "identity", "-q"]


def _markers_out_file(d: Path, earlier: Path) -> list[str]:
    root = _dataset(d)
    (d / "out").write_text("a file")
    return ["markers", str(root), "-o", str(d / "out"), "-q"]


def _eval_nothing_succeeds(d: Path, earlier: Path) -> list[str]:
    root = _dataset(d, garbage=True, markers=False)
    return ["eval", str(root), "-o", str(d / "out"), "--methods", "identity", "-q",
            "--no-overlays"]


def _markers_nothing_succeeds(d: Path, earlier: Path) -> list[str]:
    root = _dataset(d, markers=False)
    return ["markers", str(root), "-o", str(d / "out"), "-q", "--no-overlays"]


def _eval_only_incomplete(d: Path, earlier: Path) -> list[str]:
    root = _dataset(d, incomplete_only=True)
    return ["eval", str(root), "-o", str(d / "out"), "--methods", "identity", "-q"]


def _eval_missing_dataset(d: Path, earlier: Path) -> list[str]:
    return ["eval", str(d / "nope"), "-o", str(d / "out"), "-q"]


def _eval_empty_dataset(d: Path, earlier: Path) -> list[str]:
    (d / "empty").mkdir()
    return ["eval", str(d / "empty"), "-o", str(d / "out"), "-q"]


def _eval_bad_method(d: Path, earlier: Path) -> list[str]:
    return ["eval", str(_dataset(d)), "-o", str(d / "out"), "--methods", "wobble", "-q"]


def _markers_bad_format(d: Path, earlier: Path) -> list[str]:
    return ["markers", str(_dataset(d)), "-o", str(d / "out"), "--formats", "xml", "-q"]


def _demo_out_file(d: Path, earlier: Path) -> list[str]:
    (d / "out").write_text("a file")
    return ["demo", "-o", str(d / "out"), "-q"]


def _train_out_dir(d: Path, earlier: Path) -> list[str]:
    (d / "model.npz").mkdir()
    return ["train-dense", str(_dataset(d)), "-o", str(d / "model.npz"), "-q"]


NESTED = "[" * 100_000 + "]" * 100_000

CLI_FAULTS = [
    # photos
    _case("image-missing", _image_case(lambda p: None), "not found"),
    _case("image-is-folder", _image_case(_dir_as_image), "not a file"),
    _case("image-self-link", _image_case(_self_link), "not found"),
    _case("image-empty", _image_case(b""), "empty"),
    _case("image-dev-zero-link", _image_case(lambda p: p.symlink_to("/dev/zero")), "not a file"),
    _case("image-garbage", _image_case(b"this is no photo at all"), "cannot decode"),
    _case("png-truncated", _image_case(lambda p: p.write_bytes((SAMPLE / "before.png").read_bytes()[:200])),
          "cannot decode"),
    _case("png-header-only", _image_case(b"\x89PNG\r\n\x1a\n"), "cannot decode"),
    _case("png-zero-width", _image_case(_png_header(0, 100)), "cannot decode"),
    _case("png-40000x40000", _image_case(_png_header(40000, 40000)), "megapixels"),
    _case("png-30000x30000", _image_case(_png_header(30000, 30000)), "megapixels"),
    _case("png-2^32-wide", _image_case(_png_header(2**32 - 1, 2)), "megapixels"),
    _case("jpeg-65535x65535", _image_case(_jpeg_header(65535, 65535), "bad.jpg"), "megapixels"),
    _case("jpeg-no-frame", _image_case(b"\xff\xd8\xff\xd9", "bad.jpg"), "cannot decode"),
    _case("jpeg-bad-segment", _image_case(b"\xff\xd8\xff\xe0\x00\x01", "bad.jpg"), "cannot decode"),
    _case("tiff-le-100000^2", _image_case(_tiff_header(100_000, 100_000), "bad.tif"), "megapixels"),
    _case("tiff-be-100000^2", _image_case(_tiff_header(100_000, 100_000, big_endian=True),
                                          "bad.tif"), "megapixels"),
    _case("bigtiff-be-huge", _image_case(_tiff_header(2**40, 3, big_endian=True, bigtiff=True),
                                         "bad.tif"), "megapixels"),
    _case("tiff-ifd-past-end", _image_case(_tiff_header(10, 10, ifd_offset=10**6), "bad.tif"),
          "cannot decode"),
    _case("tiff-float32", _image_case(_float_tiff, "bad.tif"), "8-bit"),
    _case("pixel-limit-env", _image_case(lambda p: shutil.copy(SAMPLE / "before.png", p)),
          "WOOLVIEW_MAX_PIXELS", env={"WOOLVIEW_MAX_PIXELS": "100000"}),
    _case("pixel-limit-env-garbage", _image_case(lambda p: shutil.copy(SAMPLE / "before.png", p)),
          "WOOLVIEW_MAX_PIXELS", env={"WOOLVIEW_MAX_PIXELS": "lots"}),
    _case("image-gif-suffix", _image_case(b"GIF89a", "bad.gif"), "unsupported"),
    _case("image-tiny", _image_case(lambda p: cv2.imwrite(str(p), np.zeros((10, 10, 3), np.uint8))),
          "too small"),
    _case("image-constant", _image_case(_constant), "blank"),
    _case("sizes-differ", _size_mismatch, "differ in size"),
    _case("no-fleece", _black_pair, "no fleece"),
    # the output folder
    _case("out-is-file", _out_is_file, "is a file"),
    _case("out-below-file", _out_below_file, "part of its path is a file"),
    _case("out-cannot-be-made", _out_cannot_be_made, "cannot create output folder"),
    _case("out-not-writable", _out_not_writable, "not writable", patch=_deny_writes),
    _case("out-clashes-with-inputs", _clash, "would overwrite the input"),
    _case("out-clash-hardlink", _clash_hardlink, "would overwrite the input"),
    _case("out-clash-symlink", _clash_symlink, "would overwrite the input"),
    # configuration files and options (the run would write into an earlier result)
    _case("config-is-folder", lambda d, e: _register(*_pair(d), _copy_earlier(d, e), "--config",
                                                     str(d)), "is a folder"),
    _case("config-dev-zero", lambda d, e: _register(*_pair(d), _copy_earlier(d, e), "--config",
                                                    "/dev/zero"), "not a regular file"),
    _case("config-too-large", _config_too_large, "larger than"),
    _case("config-missing", lambda d, e: _register(*_pair(d), _copy_earlier(d, e), "--config",
                                                   str(d / "none.json")), "not found"),
    _case("config-not-json", _config_case(text="{deform: tps"), "not valid JSON"),
    _case("config-not-utf8", _config_case(text=b'{"seed": "\xff\xfe"}'), "not valid JSON"),
    _case("config-array", _config_case(text="[1, 2]"), "JSON object"),
    _case("config-nested-100k", _config_case(text=NESTED), "nested too deeply"),
    _case("config-unknown-key", _config_case({"deform.wobble": 1}), "deform.wobble"),
    _case("tps-smoothing-inf", _config_case({"deform.method": "tps",
                                             "deform.tps_smoothing": float("inf")}), "finite"),
    _case("tau-inf", _config_case({"filter.tau": float("inf")}, base="sparse"), "filter.tau"),
    _case("tau-nan", _config_case({"filter.tau": float("nan")}, base="sparse"), "finite"),
    _case("handle-weight-1e308", _config_case({"deform.handle_weight": 1e308}, base="sparse"),
          "deform.handle_weight"),
    _case("origin-weight-1e308", _config_case({"deform.origin_weights": {"sparse": 1e308}},
                                              base="sparse"), "origin"),
    _case("origin-weight-nan", _config_case({"deform.origin_weights": {"manual": float("nan")}}),
          "origin_weights"),
    _case("ed-node-spacing-1e300", _config_case({"deform.ed_node_spacing": 1e300}), "ed_node_spacing"),
    _case("max-features-2^31", _config_case({"features.max_features": 2**31}), "max_features"),
    _case("smooth-radius-1e30", _config_case({"skirting.smooth_radius": 10**30}), "smooth_radius"),
    _case("edge-margin-1e300", _config_case({"skirting.edge_margin": 1e300}), "edge_margin"),
    _case("config-seed-string", _config_case({"seed": "zero"}), "seed"),
    _case("seed-negative-tps", _args_case("--seed", "-1", "--deform", "tps"), "seed"),
    _case("seed-2^63", _args_case("--seed", str(2**63)), "seed"),
    _case("seed-2^31", _args_case("--seed", str(2**31)), "seed"),
    _case("deform-unknown", _args_case("--deform", "wobble"), "deform.method"),
    _case("preset-unknown", _args_case("--preset", "fancy"), "unknown preset"),
    _case("dense-model-meta-empty", _dense_model_case({}), "(k)"),
    # other commands
    _case("eval-out-is-file", _eval_out_file, "is a file"),
    _case("eval-dataset-missing", _eval_missing_dataset, "not found"),
    _case("eval-dataset-empty", _eval_empty_dataset, "no before/after pairs"),
    _case("eval-method-unknown", _eval_bad_method, "wobble"),
    _case("eval-only-incomplete", _eval_only_incomplete, "after photo is missing"),
    _case("eval-nothing-succeeds", _eval_nothing_succeeds, "no method succeeded", writes=True),
    _case("markers-out-is-file", _markers_out_file, "is a file"),
    _case("markers-format-unknown", _markers_bad_format, "unknown export format"),
    _case("markers-nothing-succeeds", _markers_nothing_succeeds, "no pair could be exported",
          writes=True),
    _case("demo-out-is-file", _demo_out_file, "is a file"),
    _case("train-dense-out-is-folder", _train_out_dir, "is a folder"),
]


@pytest.fixture(scope="module")
def earlier_result(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished rigid result of the sample pair, copied into the cases that write into one."""
    out = tmp_path_factory.mktemp("earlier") / "result"
    res = runner.invoke(app, _register(SAMPLE / "before.png", SAMPLE / "after.png", out,
                                       "--preset", "rigid"))
    assert res.exit_code == 0, res.output
    load_result(out)
    return out


def _one_error_line(res: Any) -> str:
    assert "Traceback" not in res.output, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert res.exit_code == 2, (res.exit_code, res.output)
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    return lines[0]


@pytest.mark.parametrize("fault", CLI_FAULTS, ids=[f.id for f in CLI_FAULTS])
def test_cli_fault(fault: Fault, tmp_path: Path, earlier_result: Path,
                   monkeypatch: pytest.MonkeyPatch) -> None:
    args = fault.make(tmp_path, earlier_result)
    before = _snapshot(tmp_path)
    if fault.patch is not None:
        fault.patch(monkeypatch)
    res = runner.invoke(app, args, env=fault.env)
    line = _one_error_line(res)
    assert fault.message.lower() in line.lower(), line
    after = _snapshot(tmp_path)
    if fault.writes:
        assert {k: after.get(k) for k in before} == before
    else:
        assert after == before, sorted(set(after) ^ set(before))
    for manifest in tmp_path.rglob(MANIFEST):
        load_result(manifest.parent)  # an earlier result still verifies


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0,
                    reason="permissions do not stop root")
def test_cli_read_only_output_folder(tmp_path: Path, earlier_result: Path) -> None:
    before, after = _pair(tmp_path)
    out = _copy_earlier(tmp_path, earlier_result)
    out.chmod(0o500)
    try:
        snap = _snapshot(tmp_path)
        line = _one_error_line(runner.invoke(app, _register(before, after, out)))
        assert "not writable" in line and _snapshot(tmp_path) == snap
    finally:
        out.chmod(0o700)


def test_ctrl_c_says_interrupted(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import woolview.pipeline

    def interrupted(*args: Any, **kwargs: Any) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(woolview.pipeline, "register", interrupted)
    before, after = _pair(tmp_path)
    res = runner.invoke(app, _register(before, after, tmp_path / "out"))
    assert res.exit_code == 130
    assert res.stderr.strip() == "error: interrupted"
    assert not (tmp_path / "out").exists()  # made for the run, removed while still empty


def test_ctrl_c_leaves_no_temporary_of_a_killed_run(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """A run that claims a folder removes what a killed run left there before it works,
    so a Ctrl-C during the registration leaves no temporary behind either."""
    import woolview.pipeline

    def interrupted(*args: Any, **kwargs: Any) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(woolview.pipeline, "register", interrupted)
    before, after = _pair(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    stale = [out / ".overlay.png.29nwlt3k.tmp", out / ".woolview-probe-x1y2.tmp"]
    for p in stale:
        p.write_bytes(b"left by a killed run")
    mine = out / ".notes.txt.tmp"  # not one of woolview's files: left alone
    mine.write_bytes(b"the user's")
    res = runner.invoke(app, _register(before, after, out))
    assert res.exit_code == 130 and res.stderr.strip() == "error: interrupted"
    assert not any(p.exists() for p in stale) and mine.read_bytes() == b"the user's"


def test_grey_photos_register(tmp_path: Path, earlier_result: Path) -> None:
    """Grey photos load as three equal channels; the fleece is found by brightness."""
    paths = []
    for name in ("before", "after"):
        grey = cv2.cvtColor(cv2.imread(str(SAMPLE / f"{name}.png")), cv2.COLOR_BGR2GRAY)
        cv2.imwrite(str(tmp_path / f"{name}.png"), grey)
        paths.append(tmp_path / f"{name}.png")
    res = runner.invoke(app, _register(*paths, tmp_path / "out", "--preset", "rigid"))
    assert res.exit_code == 0, res.output
    grey_mask = load_result(tmp_path / "out").arrays["before_mask"] > 0
    colour_mask = load_result(earlier_result).arrays["before_mask"] > 0
    assert (grey_mask & colour_mask).sum() / (grey_mask | colour_mask).sum() > 0.99


def test_eval_names_the_pairs_it_skips(tmp_path: Path) -> None:
    root = _dataset(tmp_path)
    shutil.copy(SAMPLE / "before.png", root / "fleece00" / "01_00.png")  # step 01 has no after
    res = runner.invoke(app, ["eval", str(root), "-o", str(tmp_path / "out"), "--methods",
                              "identity", "-q", "--no-overlays"])
    assert res.exit_code == 0, res.output
    assert res.stderr.strip() == "warning: skipped fleece00/01: its after photo is missing"
    assert (tmp_path / "out" / "results.csv").is_file()


# --------------------------------------------------------------------------- project files


def _project_doc(folder: Path) -> dict[str, Any]:
    for name in ("before.png", "after.png"):
        (folder / name).write_bytes(b"not read")
    t = MatchTable()
    t.append(MatchRow((1.0, 2.0), (3.0, 4.0)))
    t.append(MatchRow((5.0, 6.0), (7.0, 8.0), origin="sparse"))
    markers = MarkerTable([[1, 2], [3, 4]], ["red", "blue"], [[1, 2]], ["red"], [0, -1])
    p = Project(folder / "before.png", folder / "after.png", matches=t, markers=markers)
    return p.to_json(folder)


def _set(path: str, value: Any) -> Callable[[dict], None]:
    def edit(doc: dict) -> None:
        node: Any = doc
        *parents, last = path.split(".")
        for p in parents:
            node = node[int(p)] if isinstance(node, list) else node[p]
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
    return edit


def _drop(path: str) -> Callable[[dict], None]:
    def edit(doc: dict) -> None:
        node: Any = doc
        *parents, last = path.split(".")
        for p in parents:
            node = node[p]
        del node[last]
    return edit


PROJECT_FAULTS: list[tuple[str, Callable[[dict], None] | str | bytes, str]] = [
    ("before-is-number", _set("images.before", 5), "images.before"),
    ("after-missing", _drop("images.after"), "'images.after' is missing"),
    ("image-entry-empty", _set("images.before", {}), "images.before"),
    ("marker-image-number", _set("images.before_markers", 3), "images.before_markers"),
    ("images-is-list", _set("images", []), "images"),
    ("matches-is-list", _set("matches", [1, 2]), "matches"),
    ("markers-is-list", _set("markers", [1, 2]), "markers"),
    ("ui-is-list", _set("ui", [1, 2]), "ui"),
    ("summary-is-text", _set("summary", "good"), "summary"),
    ("autosave-of-number", _set("autosave_of", 123), "autosave_of"),
    ("name-is-number", _set("name", 5), "name"),
    ("config-is-text", _set("config", "sparse"), "config"),
    ("config-invalid", _set("config.deform.mesh_spacing", 1), "configuration"),
    ("config-handle-weight-huge", _set("config.deform.handle_weight", 1e308), "handle_weight"),
    ("schema-true", _set("schema", True), "schema"),
    ("schema-text", _set("schema", "2"), "schema"),
    ("schema-missing", _drop("schema"), "schema"),
    ("schema-newer", _set("schema", 99), "newer woolview"),
    ("kind-other", _set("kind", "something-else"), "not a woolview project"),
    ("match-x-nan", _set("matches.rows.0.0", float("nan")), "before_x"),
    ("match-y-inf", _set("matches.rows.0.3", float("inf")), "after_y"),
    ("match-x-huge", _set("matches.rows.1.2", 1e300), "after_x"),
    ("match-x-text", _set("matches.rows.0.1", "12"), "before_y"),
    ("match-x-bool", _set("matches.rows.0.1", True), "before_y"),
    ("match-origin-unknown", _set("matches.rows.0.5", "magic"), "origin"),
    ("match-active-text", _set("matches.rows.0.6", "yes"), "active"),
    ("match-weight-negative", _set("matches.rows.0.9", -1.0), "weight"),
    ("match-weight-huge", _set("matches.rows.0.9", 1e308), "weight"),
    ("match-score-nan", _set("matches.rows.0.4", float("nan")), "score"),
    ("match-row-short", _set("matches.rows.0", [1, 2, 3]), "rows[0]"),
    ("match-row-number", _set("matches.rows.1", 7), "rows[1]"),
    ("match-rows-object", _set("matches.rows", {"a": 1}), "matches.rows"),
    ("match-column-missing", _set("matches.columns", ["before_x"]), "columns"),
    ("match-column-twice", lambda d: d["matches"]["columns"].append("weight"), "twice"),
    ("marker-x-nan", _set("markers.before.0.0", float("nan")), "before[0] x"),
    ("marker-row-short", _set("markers.after.0", [1]), "after[0]"),
    ("marker-colour-number", _set("markers.before.1.2", 4), "colour"),
    ("marker-pair-minus-one", _set("markers.pairs", [[-1, 0]]), "pairs[0]"),
    ("marker-pair-out-of-range", _set("markers.pairs", [[0, 5]]), "pairs[0]"),
    ("marker-pair-twice", _set("markers.pairs", [[0, 0], [1, 0]]), "twice"),
    ("marker-pair-triple", _set("markers.pairs", [[0, 0, 0]]), "pairs[0]"),
    ("marker-pair-text", _set("markers.pairs", [["0", 0]]), "markers.pairs"),
    ("ui-nested-deep", _set("ui", {"a": json.loads("[" * 40 + "]" * 40)}), "nested"),
    ("nested-100k", '{"schema": 2, "kind": "woolview-project", "images": ' + NESTED + "}",
     "nested"),
    ("not-an-object", "[1, 2, 3]", "not a woolview project"),
    ("truncated-json", '{"schema": 2, "images": {', "invalid JSON"),
    ("empty-file", "", "empty"),
    ("not-utf8", b"\xff\xfe\x00garbage", "not a text file"),
    ("png-bytes", b"\x89PNG\r\n\x1a\n\x00\x00", "not a"),
]


@pytest.mark.parametrize("case", PROJECT_FAULTS, ids=[c[0] for c in PROJECT_FAULTS])
def test_project_fault(case: tuple, tmp_path: Path) -> None:
    _, edit, message = case
    path = tmp_path / "p.woolview"
    if isinstance(edit, bytes):
        path.write_bytes(edit)
    elif isinstance(edit, str):
        path.write_text(edit)
    else:
        doc = _project_doc(tmp_path)
        edit(doc)
        path.write_text(json.dumps(doc))
    snap = _snapshot(tmp_path)
    with pytest.raises(ProjectError) as info:
        pj.load_project(path, check_images=False)
    text = str(info.value)
    assert "\n" not in text and message in text, text
    assert _snapshot(tmp_path) == snap


def test_project_files_that_are_too_large_or_folders(tmp_path: Path) -> None:
    big = tmp_path / "big.woolview"
    with open(big, "wb") as fh:  # sparse: no disk used
        fh.truncate(pj.MAX_PROJECT_BYTES + 1)
    with pytest.raises(ProjectError, match="larger than"):
        pj.load_project(big)
    with pytest.raises(ProjectError, match="is a folder"):
        pj.load_project(tmp_path)


def test_project_from_a_device_is_refused() -> None:
    with pytest.raises(ProjectError, match="not a regular file"):
        pj.load_project("/dev/zero")


def test_the_valid_document_of_the_table_loads(tmp_path: Path) -> None:
    """The document the project cases damage is itself fine (each case tests one fault)."""
    path = tmp_path / "p.woolview"
    path.write_text(json.dumps(_project_doc(tmp_path)))
    p = pj.load_project(path)
    assert len(p.matches) == 2 and list(p.markers.pair) == [0, -1]


# --------------------------------------------------------------------------- dense models


def _npz(path: Path, **arrays: Any) -> None:
    np.savez(path, **arrays)


def _model_arrays(meta: Any = None, **changes: Any) -> dict[str, Any]:
    w = _weights({"k": 5})
    arrays = {"format": np.array("woolview-dense-mlp/2"),
              "meta": np.array(json.dumps({"k": 5} if meta is None else meta)),
              "mean": w.mean, "std": w.std, "w0": w.layers[0][0], "b0": w.layers[0][1],
              "w1": w.layers[1][0], "b1": w.layers[1][1]}
    arrays.update(changes)
    return arrays


MODEL_FAULTS: list[tuple[str, Callable[[Path], None], str]] = [
    ("meta-empty", lambda p: save_weights(p, _weights({})), "(k)"),
    ("meta-no-k", lambda p: save_weights(p, _weights({"residual_scale": 12.0})), "(k)"),
    ("meta-k-text", lambda p: save_weights(p, _weights({"k": "5"})), "(k)"),
    ("meta-k-mismatch", lambda p: save_weights(p, _weights({"k": 3})), "k=3"),
    ("meta-scale-text", lambda p: save_weights(p, _weights({"k": 5, "residual_scale": "big"})),
     "residual_scale"),
    ("meta-scale-negative", lambda p: save_weights(p, _weights({"k": 5, "residual_scale": -1})),
     "residual_scale"),
    ("meta-trim-float", lambda p: save_weights(p, _weights({"k": 5, "trim": 0.5})), "trim"),
    ("meta-bin-size-1", lambda p: save_weights(p, _weights({"k": 5, "bin_size": 1})), "bin_size"),
    ("meta-not-object", lambda p: _npz(p, **_model_arrays(meta=[1, 2])), "JSON object"),
    ("meta-not-json", lambda p: _npz(p, **{**_model_arrays(), "meta": np.array("{")}),
     "cannot read"),
    ("format-other", lambda p: _npz(p, **_model_arrays(format=np.array("other/1"))),
     "not a woolview dense model"),
    ("weights-nan", lambda p: _npz(p, **_model_arrays(w0=np.full((8, 6), np.nan, np.float32))),
     "non-finite"),
    ("std-zero", lambda p: _npz(p, **_model_arrays(std=np.zeros(6, np.float32))), "non-finite"),
    ("shapes-do-not-chain", lambda p: _npz(p, **_model_arrays(w1=np.zeros((2, 7), np.float32))),
     "do not chain"),
    ("pickled-object", lambda p: np.save(p.open("wb"), np.array([{"a": 1}], dtype=object),
                                         allow_pickle=True), "cannot read"),
    ("truncated", lambda p: (save_weights(p, _weights({"k": 5})),
                             p.write_bytes(p.read_bytes()[:120])), "cannot read"),
    ("not-a-zip", lambda p: p.write_bytes(b"hello"), "cannot read"),
]


@pytest.mark.parametrize("case", MODEL_FAULTS, ids=[c[0] for c in MODEL_FAULTS])
def test_dense_model_fault(case: tuple, tmp_path: Path) -> None:
    _, make, message = case
    path = tmp_path / "model.npz"
    make(path)
    snap = _snapshot(tmp_path)
    with pytest.raises(ConfigError) as info:
        load_weights(path)
    assert "\n" not in str(info.value) and message in str(info.value), str(info.value)
    assert _snapshot(tmp_path) == snap


# --------------------------------------------------------------------------- result folders


def _rehash(folder: Path, name: str) -> None:
    """Make the manifest agree with an edited file, so only the cross-check can catch it."""
    manifest = json.loads((folder / MANIFEST).read_text())
    data = (folder / name).read_bytes()
    manifest["files"][name] = {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    (folder / MANIFEST).write_text(json.dumps(manifest))


def _edit_report_size(folder: Path) -> None:
    report = json.loads((folder / "report.json").read_text())
    report["inputs"]["width"] += 1
    (folder / "report.json").write_text(json.dumps(report))
    _rehash(folder, "report.json")


def _drop_npz_array(folder: Path) -> None:
    with np.load(folder / "registration.npz") as data:
        arrays = {k: data[k] for k in data.files if k != "removed"}
    np.savez_compressed(folder / "registration.npz", **arrays)
    _rehash(folder, "registration.npz")


def _flip_byte(folder: Path) -> None:
    data = bytearray((folder / "overlay.png").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (folder / "overlay.png").write_bytes(bytes(data))


def _manifest_edit(edit: Callable[[dict], None]) -> Callable[[Path], None]:
    def apply(folder: Path) -> None:
        manifest = json.loads((folder / MANIFEST).read_text())
        edit(manifest)
        (folder / MANIFEST).write_text(json.dumps(manifest))
    return apply


RESULT_FAULTS: list[tuple[str, Callable[[Path], None], str]] = [
    ("marked-incomplete", lambda f: (f / INCOMPLETE).write_text("x"), "interrupted"),
    ("older-woolview-no-manifest", lambda f: (f / MANIFEST).unlink(), "unverified"),
    ("empty-folder", lambda f: [p.unlink() for p in f.iterdir()], "holds no woolview register"),
    ("manifest-damaged", lambda f: (f / MANIFEST).write_text("{"), "damaged"),
    ("manifest-nested-100k", lambda f: (f / MANIFEST).write_text(NESTED), "damaged"),
    ("manifest-foreign", lambda f: (f / MANIFEST).write_text('{"kind": "x"}'), "not a woolview"),
    ("manifest-newer", _manifest_edit(lambda m: m.__setitem__("format", 9)), "format"),
    ("manifest-format-bool", _manifest_edit(lambda m: m.__setitem__("format", True)), "format"),
    ("manifest-lists-less", _manifest_edit(lambda m: m["files"].pop("overlay.png")), "does not list"),
    ("file-missing", lambda f: (f / "removed.png").unlink(), "removed.png is missing"),
    ("file-changed", _flip_byte, "overlay.png differs"),
    ("file-replaced-by-folder", lambda f: ((f / "matches.png").unlink(),
                                           (f / "matches.png").mkdir()), "matches.png is missing"),
    ("npz-lacks-array", _drop_npz_array, "lacks removed"),
    ("report-size-disagrees", _edit_report_size, "do not match"),
]


@pytest.mark.parametrize("case", RESULT_FAULTS, ids=[c[0] for c in RESULT_FAULTS])
def test_result_folder_fault(case: tuple, tmp_path: Path, earlier_result: Path) -> None:
    _, damage, message = case
    folder = tmp_path / "result"
    shutil.copytree(earlier_result, folder)
    damage(folder)
    snap = _snapshot(tmp_path)
    with pytest.raises(IncompleteResultError) as info:
        load_result(folder)
    assert "\n" not in str(info.value) and message in str(info.value), str(info.value)
    assert _snapshot(tmp_path) == snap


def test_save_result_itself_refuses_to_overwrite_the_photos(tmp_path: Path) -> None:
    """The app's export and the batch call save_result directly, not through the CLI."""
    from woolview.core.errors import OutputError
    from woolview.io.images import load_pair
    from woolview.outputs import save_result
    from woolview.pipeline import register

    shutil.copy(SAMPLE / "before.png", tmp_path / "report.json.png")
    shutil.copy(SAMPLE / "after.png", tmp_path / "matches.png")
    pair = load_pair(tmp_path / "report.json.png", tmp_path / "matches.png")
    result = register(pair, "rigid")
    snap = _snapshot(tmp_path)
    with pytest.raises(OutputError, match="matches.png would overwrite the input"):
        save_result(result, pair, tmp_path)
    assert _snapshot(tmp_path) == snap
    paths = save_result(result, pair, tmp_path / "elsewhere")
    assert load_result(tmp_path / "elsewhere").paths == paths


def test_result_folder_missing(tmp_path: Path) -> None:
    with pytest.raises(IncompleteResultError, match="not found"):
        load_result(tmp_path / "none")

