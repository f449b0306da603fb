"""Where the built `kestrel` and `firmware-sim` are: one rule for every tool and the tests.

1. `KESTREL_BIN_DIR`, when set: the binary must be there (a folder named on purpose is never
   passed over for another build).
2. The Kestrel checkout this package sits in (an editable install: Cargo.toml beside the
   `python/` folder that holds `kestrel_tools`): its `target/release`.
3. `PATH`.

`kestrel sitl` starts the `firmware-sim` beside its own executable, so the two come from one
build. A missing binary is a BinaryNotFound whose message is one line saying what to set or
build; the command-line tools print it and exit 2 before anything starts."""

import os
import shutil
from pathlib import Path

ENV = "KESTREL_BIN_DIR"


class BinaryNotFound(RuntimeError):
    """A built binary the rule above does not find: one line, what to set or build."""


def checkout() -> Path | None:
    """The Kestrel checkout this package was installed from (editable), or None: the folder
    holding Cargo.toml beside `python/kestrel_tools`."""
    root = Path(__file__).resolve().parents[2]
    return root if (root / "Cargo.toml").is_file() and (root / "python" / "kestrel_tools").is_dir() else None


def _build(name: str) -> str:
    """The cargo command that builds `name`."""
    if name.startswith("examples/"):
        return f"cargo build --release -p firmware-sim --example {name.split('/', 1)[1]}"
    return "cargo build --release --workspace"


def find(name: str) -> Path:
    """The path of the built binary `name` (kestrel, firmware-sim; examples/initial_condition),
    by the rule in this module's doc; BinaryNotFound if the rule finds none."""
    env = os.environ.get(ENV)
    if env:
        path = Path(env) / name
        if path.is_file() and os.access(path, os.X_OK):
            return path
        raise BinaryNotFound(f"{name} not found in {ENV}={env}: build it there "
                             f"({_build(name)}) or point {ENV} at the folder that has it")
    root = checkout()
    if root is not None:
        path = root / "target" / "release" / name
        if path.is_file() and os.access(path, os.X_OK):
            return path
    on_path = "/" not in name  # a binary of a subfolder (examples/...) is no command on PATH
    found = shutil.which(name) if on_path else None
    if found:
        return Path(found)
    where = (f"{root / 'target' / 'release'} (build it: {_build(name)} in {root})"
             if root is not None else "this package's folder is no Kestrel checkout")
    raise BinaryNotFound(f"{name} not found: not in {where}{', nor on PATH' if on_path else ''}; "
                         f"set {ENV} to the folder of the built binaries")


def sitl() -> Path:
    """`kestrel` (find) with the `firmware-sim` it starts beside it: what `kestrel sitl` needs;
    BinaryNotFound naming the one missing."""
    kestrel = find("kestrel")
    plant = kestrel.parent / "firmware-sim"
    if not plant.is_file():
        raise BinaryNotFound(f"firmware-sim not found beside {kestrel} (kestrel sitl starts the plant from its own "
                             f"folder): build both with {_build('kestrel')}")
    return kestrel
