"""The public data sets fastvg's commands read by default (SOTA, Omniglot): where they are found, how to get them.

Finding (:func:`find_dataset`): a folder given with ``--data`` alone when
given; else the first of ``$FASTVG_DATA``, ``../shared/datasets`` (relative to
the working directory: the project's shared folder beside a checkout) and the
per-user data folder (:func:`default_data_dir`, ``~/.local/share/fastvg/datasets``
on Linux) that holds ``<name>/``. When none does, the one-line error names the
command that fetches it.

Getting (:func:`get_dataset`, ``fastvg data get NAME``): every file of the
public original at a pinned commit, each checked against the SHA-256 in the
registry beside this module (``sota.txt``, ``omniglot.txt``; pooch does the
checking and retries). A file cut off part-way is kept as ``<file>.part`` and
the next try asks only for the rest (HTTP Range); files already there and
intact are not fetched again.

SOTA (Small Objects daTAset) is by José Miguel Cano Santín (2019), CC BY 4.0;
Omniglot by Lake, Salakhutdinov and Tenenbaum (2015), MIT licence.
"""

from __future__ import annotations

import os
import re
from contextlib import nullcontext
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import platformdirs

from fastvg.errors import DatasetError
from fastvg.progress import bar

#: Environment variable naming a folder that holds sota/ and omniglot/.
DATA_ENV = "FASTVG_DATA"
#: The project's shared data folder, relative to the working directory (a checkout's sibling).
SHARED_DATA = Path("..") / "shared" / "datasets"
#: Registries with more files than this get one bar over files instead of a byte bar per file.
PER_FILE_BARS_UP_TO = 10
#: Bytes read from the network at a time.
CHUNK = 1 << 16


@dataclass(frozen=True)
class PublicDataset:
    """A public data set fastvg can download: name (its folder), title, credit, where its files are.

    base_url: URL prefix of the files at the pinned commit (a file's URL is
    base_url + its registry name unless its registry line gives one);
    registry: the file listing ``name sha256:HASH [URL]`` (pooch's format): a
    name beside this module, or a Path.
    """

    name: str
    title: str
    credit: str
    source: str
    base_url: str
    registry: str | Path

    def files(self) -> dict[str, str]:
        """Registry name -> ``sha256:HASH`` of every file of the data set."""
        return _read_registry(self)[0]

    def is_complete(self, folder: Path) -> bool:
        """Whether every file of the registry is in folder (a finished `fastvg data get`)."""
        return all((folder / name).is_file() for name in self.files())


SOTA_COMMIT = "0d265388628f76f65096f4a3954710e2cd8b2d51"
OMNIGLOT_COMMIT = "057f034baf2ecb8530bc5710e5a23584d2a519cc"

DATASETS: dict[str, PublicDataset] = {
    "sota": PublicDataset(
        name="sota",
        title="SOTA",
        credit="SOTA (Small Objects daTAset) by José Miguel Cano Santín (2019), CC BY 4.0",
        source="GitHub jcanosan/Interactive-robot-with-neural-networks, utils/datasets/sota_dataset",
        base_url=(
            "https://raw.githubusercontent.com/jcanosan/Interactive-robot-with-neural-networks/"
            f"{SOTA_COMMIT}/utils/datasets/sota_dataset/"
        ),
        registry="sota.txt",
    ),
    "omniglot": PublicDataset(
        name="omniglot",
        title="Omniglot",
        credit="Omniglot by Lake, Salakhutdinov and Tenenbaum (2015), MIT licence",
        source="GitHub brendenlake/omniglot, python/",
        base_url=f"https://raw.githubusercontent.com/brendenlake/omniglot/{OMNIGLOT_COMMIT}/python/",
        registry="omniglot.txt",
    ),
}


def _read_registry(ds: PublicDataset) -> tuple[dict[str, str], dict[str, str]]:
    """(name -> hash, name -> URL where the line gives one) from the registry file, in pooch's format."""
    hashes: dict[str, str] = {}
    urls: dict[str, str] = {}
    if isinstance(ds.registry, Path):
        text = ds.registry.read_text(encoding="utf-8")
    else:
        text = resources.files(__name__).joinpath(ds.registry).read_text(encoding="utf-8")
    for line in text.splitlines():
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        hashes[parts[0]] = parts[1]
        if len(parts) > 2:
            urls[parts[0]] = parts[2]
    return hashes, urls


def dataset(name: str) -> PublicDataset:
    """The public data set called name; DatasetError naming the known ones otherwise."""
    try:
        return DATASETS[name]
    except KeyError:
        raise DatasetError(f"Unknown data set {name!r}; fastvg can get: {', '.join(DATASETS)}.") from None


def default_data_dir() -> Path:
    """The per-user folder `fastvg data get` downloads into (``<user data dir>/fastvg/datasets``)."""
    return Path(platformdirs.user_data_dir("fastvg")) / "datasets"


def get_command(name: str) -> str:
    """The command that fetches a data set, as the user types it."""
    return f"fastvg data get {name}"


def with_fetch_hint(message: str, path: str | Path) -> str:
    """message, then how to get path when it is missing and lies in a public data set's folder.

    A fresh clone has no ../shared, so the README's ``../shared/datasets/sota/apple/apple0.png`` (or a camera
    spec ``dir:../shared/datasets/sota/apple``: its parts are read the same way) is missing there; the added
    sentence names the command that fetches the data set and the one that shows where it went.
    """
    given = Path(path).expanduser()
    name = next((part for part in given.parts if part in DATASETS), None)
    if name is None or given.exists():
        return message
    return (
        f"{message} It is part of {DATASETS[name].title}: `{get_command(name)}` fetches it and "
        "`fastvg data where` shows its folder."
    )


def find_dataset(name: str, data: str | Path | None = None) -> Path:
    """The folder of a public data set: data/<name> when data is given, else the first place that holds it.

    Looks in $FASTVG_DATA, ../shared/datasets, then the per-user data folder
    (there only a complete download counts). DatasetError, one line naming
    the command that fetches it, when none holds it.
    """
    ds = dataset(name)
    if data is not None:
        folder = Path(data).expanduser() / name
        if folder.exists():
            return folder
        raise DatasetError(
            f"No {ds.title} at {folder}: point --data at a folder holding {name}/, "
            f"or fetch it there with `{get_command(name)} --dir {data}`."
        )
    looked: list[str] = []
    env = os.environ.get(DATA_ENV)
    for root in ([Path(env).expanduser()] if env else []) + [SHARED_DATA]:
        if (root / name).exists():
            return root / name
        looked.append(str(root / name))
    mine = default_data_dir() / name
    if mine.exists() and ds.is_complete(mine):
        return mine
    partial = " (the download there is incomplete: the same command finishes it)" if mine.exists() else ""
    looked.append(str(mine))
    raise DatasetError(f"{ds.title} not found in {', '.join(looked)}; fetch it with `{get_command(name)}`{partial}.")


class ResumingDownloader:
    """A pooch downloader that keeps what arrived in ``part`` and, on the next try, asks only for the rest.

    pooch hands it a temporary file to fill; the bytes go to ``part`` first
    (kept when the connection breaks) and are moved into pooch's file when
    the server has sent everything; pooch then checks the hash.
    """

    def __init__(self, part: Path, desc: str, show_bar: bool = True, timeout_s: float = 60.0) -> None:
        self.part = part
        self.desc = desc
        self.show_bar = show_bar
        self.timeout_s = timeout_s

    def __call__(self, url: str, output_file: str, pooch: object, check_only: bool = False) -> bool | None:
        import requests

        if check_only:
            with requests.head(url, allow_redirects=True, timeout=self.timeout_s) as resp:
                return resp.status_code == 200
        have = self.part.stat().st_size if self.part.is_file() else 0
        # identity: byte offsets must be those of the file, not of a compressed stream
        headers = {"Accept-Encoding": "identity"}
        if have:
            headers["Range"] = f"bytes={have}-"
        with requests.get(url, headers=headers, stream=True, timeout=self.timeout_s) as resp:
            if not (have and resp.status_code == 416):  # 416: nothing past what we have, the part is whole
                resp.raise_for_status()
                if resp.status_code != 206:
                    have = 0  # the server sends the whole file again
                size = int(resp.headers.get("Content-Length", 0) or 0)
                progress = (
                    bar(have + size, desc=self.desc, unit="B", unit_scale=True) if self.show_bar else nullcontext()
                )
                with open(self.part, "ab" if have else "wb") as out, progress as shown:
                    if shown is not None:
                        shown.update(have)
                    for chunk in resp.iter_content(CHUNK):
                        out.write(chunk)
                        if shown is not None:
                            shown.update(len(chunk))
                got = self.part.stat().st_size
                if size and got < have + size:  # a server that closed early without an error
                    raise requests.ConnectionError(f"{got} of {have + size} bytes arrived")
        os.replace(self.part, output_file)
        return None


_HASH_MISMATCH = re.compile(r"expected (?P<expected>\S+) but got (?P<got>[0-9a-fA-F]+)")


def get_dataset(
    name: str | PublicDataset, root: str | Path | None = None, retries: int = 2, base_url: str | None = None
) -> Path:
    """Download a public data set into root/<name> (default: the per-user data folder); returns that folder.

    Files already there with the right hash are kept; every other file is
    fetched (resuming a cut-off one) and checked against its pinned SHA-256.
    base_url replaces the data set's (tests serve the files on loopback).
    DatasetError with what to do when a download fails or a hash differs.
    """
    import pooch
    import requests

    ds = name if isinstance(name, PublicDataset) else dataset(name)
    name = ds.name
    target = (Path(root).expanduser() if root is not None else default_data_dir()) / ds.name
    hashes, urls = _read_registry(ds)
    if base_url is not None:
        urls = {}
    pooch.get_logger().setLevel("WARNING")  # pooch says "Downloading ..." for every file otherwise
    pup = pooch.create(
        path=target, base_url=base_url or ds.base_url, registry=hashes, urls=urls, retry_if_failed=retries
    )
    again = get_command(name) + (f" --dir {root}" if root is not None else "")
    names = sorted(hashes)
    per_file = len(names) <= PER_FILE_BARS_UP_TO
    overall = nullcontext() if per_file else bar(len(names), desc=f"downloading {name}", unit="file")
    with overall as shown:
        for fname in names:
            part = target / f"{fname}.part"
            try:
                target.joinpath(fname).parent.mkdir(parents=True, exist_ok=True)
                pup.fetch(fname, downloader=ResumingDownloader(part, f"{name}/{fname}", show_bar=per_file))
            except requests.RequestException as exc:
                kept = " (what arrived is kept)" if part.is_file() else ""
                raise DatasetError(
                    f"Could not download {pup.get_url(fname)}: {_reason(exc)}{kept}; run `{again}` again to resume."
                ) from None
            except ValueError as exc:
                m = _HASH_MISMATCH.search(str(exc))
                if not m:
                    raise
                raise DatasetError(
                    f"{pup.get_url(fname)} does not match its pinned SHA-256 (expected "
                    f"{m['expected'].split(':')[-1]}, got {m['got']}); it was not kept. Run "
                    f"`{again}` again; if it fails the same way, the original has "
                    "changed: please report it."
                ) from None
            except OSError as exc:
                raise DatasetError(
                    f"Could not write {target / fname}: {exc.strerror or exc}; choose another folder with --dir."
                ) from None
            if shown is not None:
                shown.update(1)
    return target


def _reason(exc: Exception) -> str:
    """A short reason for a failed request (no Python internals)."""
    import requests

    if isinstance(exc, requests.HTTPError) and exc.response is not None:
        return f"HTTP {exc.response.status_code} {exc.response.reason or ''}".strip()
    if isinstance(exc, requests.Timeout):
        return "the server did not answer in time"
    if isinstance(exc, (requests.ConnectionError, requests.exceptions.ChunkedEncodingError)):
        return "the connection failed or broke off"
    return type(exc).__name__
