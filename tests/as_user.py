"""Running part of a test as an unprivileged user, for tests whose point is what a user who
is not root meets (read-only folders, files another user unpacked). CI runs as root; the
test then drops privileges itself: the part runs in a child process as user ``nobody``
(``setpriv``, util-linux). As another user the test runs that part in-process."""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path


def nobody() -> list[str] | None:
    """The command prefix that runs a command as user nobody, if this process is root and
    setpriv exists; else None."""
    setpriv = shutil.which("setpriv")
    if os.geteuid() != 0 or setpriv is None:
        return None
    return [setpriv, "--reuid=nobody", "--regid=nogroup", "--clear-groups"]


def can_read(prefix: list[str], paths) -> bool:
    """Whether the user of ``prefix`` can read every path of ``paths``."""
    return subprocess.run([*prefix, "sh", "-c", 'for f; do test -r "$f" || exit 1; done', "-",
                           *map(str, paths)]).returncode == 0


def shared_folder(prefix: str) -> Path:
    """A new folder every user can read and enter (not under root's 0700 temporary
    folders): the caller removes it."""
    import tempfile

    root = Path(tempfile.mkdtemp(prefix=prefix))
    root.chmod(0o755)
    return root


def python_for(prefix: list[str]) -> str | None:
    """An interpreter the user of ``prefix`` can run that can import this project: this
    one, or (when it lives under root's home, as a pyenv Python does) the system's
    python3 of the same X.Y, which :func:`python_as` gives this one's site-packages."""
    import sys

    candidates = [sys.executable]
    system = shutil.which(f"python{sys.version_info[0]}.{sys.version_info[1]}",
                          path="/usr/bin:/usr/local/bin")
    if system:
        candidates.append(system)
    for exe in candidates:
        if subprocess.run([*prefix, exe, "-c", "pass"], capture_output=True).returncode == 0:
            return exe
    return None


def python_as(prefix: list[str], code: str, *args, cwd=None, timeout=300):
    """Run ``code`` with ``args`` in :func:`python_for`'s interpreter as the user of
    ``prefix``, with this interpreter's site-packages (and so this project) importable;
    the CompletedProcess."""
    import sysconfig

    exe = python_for(prefix)
    assert exe is not None, "no Python the user can run"
    sites = list(dict.fromkeys(sysconfig.get_paths()[k] for k in ("purelib", "platlib")))
    repo = Path(__file__).resolve().parent.parent
    boot = (f"import site, sys\nfor d in {sites!r}:\n    site.addsitedir(d)\n"
            f"sys.path.insert(0, {str(repo)!r})\nsys.argv[1:] = {list(map(str, args))!r}\n")
    env = dict(os.environ)
    if cwd is not None:
        env.update(HOME=str(cwd), TMPDIR=str(cwd), MPLCONFIGDIR=str(cwd))
    return subprocess.run([*prefix, exe, "-c", boot + code], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=timeout)
