"""Gather the runtime image's root file system into ROOT (run by the Dockerfile's builder stage).

    /opt/venv/bin/python scripts/image-rootfs.py ROOT

What the service runs and nothing else: the interpreter and its standard library (without its
test suite, IDLE, Tk, ensurepip and what builds extensions), the venv, a POSIX shell for the
image's command line, the CA bundle, and every shared library that any of their ELF files loads
(as the dynamic loader resolves it), with the symbolic links that lead to each. No package
manager, no pip, no compiler: the base image's other 200 MB stay behind.
"""

from __future__ import annotations

import glob
import os
import shutil
import stat
import subprocess
import sys
import sysconfig
from pathlib import Path

# run by the venv's interpreter: the venv, the interpreter behind it and its standard library,
# wherever the base keeps them (/usr on Debian, /usr/local on python:3.11-slim)
STDLIB = sysconfig.get_paths()["stdlib"]
WANTED = [sys.executable, STDLIB, sys.prefix, "/bin/sh", "/etc/ssl/certs/ca-certificates.crt"]
# parts of the standard library the service never imports, and the static library and make
# files for building extensions (config-3.11-*, 25 MB)
STDLIB_DROPPED = {"test", "idlelib", "tkinter", "turtledemo", "ensurepip", "lib2to3"}
ELF_MAGIC = b"\x7fELF"
LOADER = sorted(glob.glob("/lib*/ld-linux*.so.[0-9]"))[0]


def dropped(name: str) -> bool:
    return name in STDLIB_DROPPED or name.startswith("config-3.")


def copy_path(root: Path, path: str) -> None:
    """Copy ``path`` into ``root``: each symbolic link on the way as a link, then the file."""
    here = path
    while True:
        here = os.path.join(os.path.realpath(os.path.dirname(here)), os.path.basename(here))
        dest = root / here.lstrip("/")
        dest.parent.mkdir(parents=True, exist_ok=True)
        if not os.path.islink(here):
            if not dest.exists():
                shutil.copy2(here, dest)
            return
        target = os.readlink(here)
        if not os.path.lexists(dest):
            os.symlink(target, dest)
        here = target if os.path.isabs(target) else os.path.join(os.path.dirname(here), target)


def is_elf(path: Path) -> bool:
    try:
        with path.open("rb") as f:
            return f.read(4) == ELF_MAGIC
    except OSError:
        return False


def libraries(path: Path, loader: str) -> set[str]:
    """The shared libraries ``path`` loads, as the dynamic loader resolves them (``ldd`` is not
    in a minimal Debian), the loader included."""
    out = subprocess.run(
        [loader, "--list", str(path)], capture_output=True, text=True, check=False
    ).stdout
    found = set()
    for line in out.splitlines():
        parts = line.split()
        if "=>" in parts and len(parts) > parts.index("=>") + 1:
            target = parts[parts.index("=>") + 1]
            if target.startswith("/"):
                found.add(target)
        elif parts and parts[0].startswith("/"):
            found.add(parts[0])
    return found


def main(root: Path) -> int:
    root.mkdir(parents=True)
    # the merged-/usr links (/bin -> usr/bin, /lib -> usr/lib, ...) as the base has them
    for name in ("bin", "lib", "lib64", "sbin"):
        if os.path.islink(f"/{name}"):
            os.symlink(os.readlink(f"/{name}"), root / name)
    elves: set[Path] = set()
    for wanted in WANTED:
        if os.path.isdir(wanted) and not os.path.islink(wanted):
            for folder, dirs, files in os.walk(wanted):
                if folder == STDLIB:
                    dirs[:] = [d for d in dirs if not dropped(d)]
                dest = root / folder.lstrip("/")
                dest.mkdir(parents=True, exist_ok=True)
                for name in files + [d for d in dirs if os.path.islink(os.path.join(folder, d))]:
                    source = Path(folder, name)
                    if os.path.lexists(dest / name):
                        continue
                    if source.is_symlink():
                        os.symlink(os.readlink(source), dest / name)
                        continue
                    shutil.copy2(source, dest / name)
                    if is_elf(source):
                        elves.add(source)
        else:
            copy_path(root, wanted)
            if is_elf(Path(os.path.realpath(wanted))):
                elves.add(Path(os.path.realpath(wanted)))
    loader = os.path.realpath(LOADER)
    needed: set[str] = {LOADER}
    for elf in elves:
        needed |= libraries(elf, loader)
    for library in sorted(needed):
        if not str(library).startswith("/opt/venv"):
            copy_path(root, library)
    # the service's user and a world-writable /tmp (the kernel's cache); its data folder, owned
    # by the user, is the Dockerfile's
    (root / "etc").mkdir(exist_ok=True)
    (root / "etc/passwd").write_text(
        "root:x:0:0:root:/root:/usr/sbin/nologin\n"
        "bodycomp:x:10001:10001::/var/lib/bodycomp:/usr/sbin/nologin\n"
    )
    (root / "etc/group").write_text("root:x:0:\nbodycomp:x:10001:\n")
    (root / "tmp").mkdir(exist_ok=True)
    (root / "tmp").chmod(stat.S_IRWXU | stat.S_IRWXG | stat.S_IRWXO | stat.S_ISVTX)
    print(f"image-rootfs: {len(elves)} ELF files, {len(needed)} shared libraries from the base")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1])))
