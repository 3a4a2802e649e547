"""`fastvg data get` and the data lookup, against an HTTP server on loopback (no internet in tests)."""

from __future__ import annotations

import hashlib
import io
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest

from conftest import NO_SOTA, SOTA
from fastvg import data as fdata
from fastvg.cli import main
from fastvg.errors import DatasetError


class FileServer:
    """Serves {path: bytes} on 127.0.0.1 with HTTP Range; paths in `cut` break off half-way the first time."""

    def __init__(self, files: dict[str, bytes]) -> None:
        self.files = dict(files)
        self.cut: set[str] = set()
        self.requests: list[tuple[str, str | None]] = []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args) -> None:  # quiet
                pass

            def do_GET(self) -> None:
                path = self.path.lstrip("/")
                rng = self.headers.get("Range")
                server.requests.append((path, rng))
                body = server.files.get(path)
                if body is None:
                    self.send_error(404)
                    return
                start = int(rng.removeprefix("bytes=").split("-")[0]) if rng else 0
                if start >= len(body) and rng:
                    self.send_response(416)
                    self.send_header("Content-Range", f"bytes */{len(body)}")
                    self.send_header("Content-Length", "0")
                    self.end_headers()
                    return
                part = body[start:]
                self.send_response(206 if rng else 200)
                if rng:
                    self.send_header("Content-Range", f"bytes {start}-{len(body) - 1}/{len(body)}")
                self.send_header("Content-Length", str(len(part)))
                self.end_headers()
                if path in server.cut:
                    server.cut.discard(path)
                    self.wfile.write(part[: len(part) // 2])
                    self.wfile.flush()
                    self.close_connection = True
                    return
                self.wfile.write(part)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/"

    def __enter__(self) -> FileServer:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


def _dataset(tmp_path: Path, files: dict[str, bytes], url: str, wrong: str | None = None) -> fdata.PublicDataset:
    """A PublicDataset over generated files, its registry holding their SHA-256 (wrong: one file's is off)."""
    lines = ["# generated for the test"]
    for name, body in sorted(files.items()):
        digest = hashlib.sha256(body + (b"x" if name == wrong else b"")).hexdigest()
        lines.append(f"{name} sha256:{digest}")
    registry = tmp_path / "registry.txt"
    registry.write_text("\n".join(lines) + "\n")
    return fdata.PublicDataset("toy", "Toy", "made for a test", "loopback", url, registry)


@pytest.fixture()
def files() -> dict[str, bytes]:
    rng = np.random.default_rng(0)
    return {"a/a0.bin": rng.bytes(300_000), "a/a1.bin": rng.bytes(1000), "b/b0.bin": rng.bytes(70_000)}


def test_get_downloads_every_file_and_checks_it(tmp_path, files):
    with FileServer(files) as srv:
        folder = fdata.get_dataset(_dataset(tmp_path, files, srv.url), tmp_path / "data", retries=0)
        assert folder == tmp_path / "data" / "toy"
        for name, body in files.items():
            assert (folder / name).read_bytes() == body
        assert not list(folder.rglob("*.part"))
        n = len(srv.requests)
        fdata.get_dataset(_dataset(tmp_path, files, srv.url), tmp_path / "data", retries=0)
        assert len(srv.requests) == n  # intact files are not fetched again


def test_interrupted_download_resumes_where_it_stopped(tmp_path, files):
    ds_files = {"big.bin": files["a/a0.bin"]}
    with FileServer(ds_files) as srv:
        ds = _dataset(tmp_path, ds_files, srv.url)
        srv.cut.add("big.bin")
        with pytest.raises(DatasetError, match="again to resume") as err:
            fdata.get_dataset(ds, tmp_path / "data", retries=0)
        assert "\n" not in str(err.value)
        part = tmp_path / "data" / "toy" / "big.bin.part"
        kept = part.stat().st_size  # what arrived before the break (up to the last whole chunk)
        assert 0 < kept <= len(ds_files["big.bin"]) // 2
        assert part.read_bytes() == ds_files["big.bin"][:kept]
        fdata.get_dataset(ds, tmp_path / "data", retries=0)
        assert (tmp_path / "data" / "toy" / "big.bin").read_bytes() == ds_files["big.bin"]
        assert srv.requests[-1] == ("big.bin", f"bytes={kept}-")  # only the rest
        assert not part.exists()


def test_retries_resume_within_one_call(tmp_path, files, monkeypatch):
    monkeypatch.setattr("time.sleep", lambda s: None)  # pooch waits between tries
    ds_files = {"big.bin": files["a/a0.bin"]}
    with FileServer(ds_files) as srv:
        srv.cut.add("big.bin")
        fdata.get_dataset(_dataset(tmp_path, ds_files, srv.url), tmp_path / "data", retries=1)
        assert (tmp_path / "data" / "toy" / "big.bin").read_bytes() == ds_files["big.bin"]
        assert srv.requests[-1][1] is not None


def test_hash_mismatch_is_a_clear_error_and_nothing_is_kept(tmp_path, files):
    with FileServer(files) as srv:
        ds = _dataset(tmp_path, files, srv.url, wrong="b/b0.bin")
        with pytest.raises(DatasetError, match="does not match its pinned SHA-256") as err:
            fdata.get_dataset(ds, tmp_path / "data", retries=0)
    msg = str(err.value)
    assert "b/b0.bin" in msg and f"fastvg data get toy --dir {tmp_path / 'data'}" in msg and "\n" not in msg
    folder = tmp_path / "data" / "toy"
    assert not (folder / "b" / "b0.bin").exists() and not list(folder.rglob("*.part"))
    assert not [p for p in folder.rglob("*") if p.is_file() and p.parent.name == "b"]  # no temporary left


def test_missing_file_on_the_server_is_a_clear_error(tmp_path, files):
    with FileServer({k: v for k, v in files.items() if k != "a/a1.bin"}) as srv:
        with pytest.raises(DatasetError, match="HTTP 404"):
            fdata.get_dataset(_dataset(tmp_path, files, srv.url), tmp_path / "data", retries=0)


@pytest.mark.parametrize("shown", ["0", "1"])
def test_progress_bar_only_when_progress_is_on(tmp_path, files, monkeypatch, capsys, shown):
    monkeypatch.setenv("FASTVG_PROGRESS", shown)
    with FileServer(files) as srv:
        fdata.get_dataset(_dataset(tmp_path, files, srv.url), tmp_path / "data", retries=0)
    err = capsys.readouterr().err
    assert (err == "") == (shown == "0")
    if shown == "1":
        assert "toy/a/a0.bin" in err


def test_registries_pin_every_file():
    sota = fdata.dataset("sota").files()
    assert len(sota) == 400 and all(h.startswith("sha256:") and len(h) == 71 for h in sota.values())
    assert {n.split("/")[0] for n in sota} >= {"apple", "stuffed_toy", "toilet_tissue"}
    omniglot = fdata.dataset("omniglot").files()
    assert {"images_background.zip", "images_evaluation.zip", "LICENSE"} <= set(omniglot)
    assert fdata.SOTA_COMMIT in fdata.dataset("sota").base_url


def test_pinned_sota_hashes_equal_the_shared_copy(tmp_path):
    """Serve ../shared's SOTA on loopback and fetch it with the real registry: every hash must hold."""
    if not SOTA.is_dir():
        pytest.skip(NO_SOTA)
    files = {str(p.relative_to(SOTA)): p.read_bytes() for p in SOTA.rglob("*.png")}
    with FileServer(files) as srv:
        folder = fdata.get_dataset("sota", tmp_path, retries=0, base_url=srv.url)
    assert fdata.dataset("sota").is_complete(folder)


def test_lookup_order_and_the_one_line_hint(tmp_path, monkeypatch):
    (tmp_path / "repo").mkdir()
    monkeypatch.chdir(tmp_path / "repo")  # ../shared/datasets is relative to the working directory
    user = tmp_path / "user"
    monkeypatch.setattr(fdata, "default_data_dir", lambda: user)
    monkeypatch.delenv(fdata.DATA_ENV, raising=False)
    with pytest.raises(DatasetError) as err:
        fdata.find_dataset("sota")
    assert "`fastvg data get sota`" in str(err.value) and "\n" not in str(err.value)
    (user / "sota" / "apple").mkdir(parents=True)  # an unfinished download does not count
    with pytest.raises(DatasetError, match="incomplete"):
        fdata.find_dataset("sota")
    shared = tmp_path / "shared" / "datasets" / "sota"
    shared.mkdir(parents=True)
    assert fdata.find_dataset("sota").resolve() == shared.resolve()
    env = tmp_path / "env"
    (env / "sota").mkdir(parents=True)
    monkeypatch.setenv(fdata.DATA_ENV, str(env))
    assert fdata.find_dataset("sota") == env / "sota"
    given = tmp_path / "given"
    (given / "sota").mkdir(parents=True)
    assert fdata.find_dataset("sota", given) == given / "sota"
    with pytest.raises(DatasetError, match="--dir"):
        fdata.find_dataset("omniglot", given)  # an explicit --data does not fall back
    with pytest.raises(DatasetError, match="Unknown data set"):
        fdata.find_dataset("imagenet")


def test_commands_name_the_fetch_command_when_data_is_missing(tmp_path, monkeypatch, capsys):
    (tmp_path / "repo").mkdir()
    monkeypatch.chdir(tmp_path / "repo")
    monkeypatch.setattr(fdata, "default_data_dir", lambda: tmp_path / "user")
    monkeypatch.delenv(fdata.DATA_ENV, raising=False)
    for argv in (
        ["bench", "--quick"],
        ["evaluate", "sota"],
        ["calibration", "sota"],
        ["simulate", "sota"],
        ["evaluate-scenes", "sota"],
        ["experiment", "3", "--quick", "--out", str(tmp_path / "out")],
        ["experiment", "1", "--quick", "--out", str(tmp_path / "out")],
        ["experiment", "all", "--omniglot", str(tmp_path), "--out", str(tmp_path / "out")],
        # the README's own paths, which a fresh clone (no ../shared) lacks
        ["evaluate", "../shared/datasets/sota", "--protocol", "thesis"],
        ["memory", "import", "../shared/datasets/sota", "--per-label", "5", "--memory", str(tmp_path / "m")],
        ["chat", "--camera", "dir:../shared/datasets/sota/apple", "--memory", str(tmp_path / "m")],
        ["collect", "--camera", "image:../shared/datasets/sota/cup/cup0.png", "--label", "cup", "--out", "c"],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "`fastvg data get " in err, (argv, err)
    monkeypatch.setattr("sys.stdin", io.StringIO("/show ../shared/datasets/sota/apple/apple0.png\n"))
    assert main(["chat", "--camera", "sim", "--memory", str(tmp_path / "m"), "--encoder", "colour-histogram"]) == 0
    assert "I can't show that" in (out := capsys.readouterr().out) and "`fastvg data get sota`" in out, out
    assert main(["data", "where"]) == 0
    out = capsys.readouterr().out
    assert "fastvg data get sota" in out and "fastvg data get omniglot" in out


def test_data_get_command(tmp_path, files, monkeypatch, capsys):
    with FileServer(files) as srv:
        ds = _dataset(tmp_path, files, srv.url)
        monkeypatch.setitem(fdata.DATASETS, "toy", ds)  # the parser's choices come from DATASETS
        assert main(["data", "get", "toy", "--dir", str(tmp_path / "d")]) == 0
    out = capsys.readouterr().out
    assert "Toy is in" in out and str(tmp_path / "d" / "toy") in out
    assert (tmp_path / "d" / "toy" / "a" / "a0.bin").read_bytes() == files["a/a0.bin"]
