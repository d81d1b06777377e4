"""The documentation stays true: its commands run, and the files and tests it names exist.

For README.md and every page under docs/:

* every ```sh / ```bash / ```console and ```python block runs, in the page's order, in one
  temporary working folder per page (so a block may use what an earlier one wrote), with the
  venv's bin first on PATH and the session's FMUs as the default build folder
  (``SPACEROBOT_BUILD_DIR``: ``build/`` in the folder, a copy of them; ``benchmarks/`` is a link
  to the repository's scripts), under a time limit. A block fails the test when it exits
  non-zero. A console block runs its ``$ `` lines.
* HTML comments right before a block steer it (several may stack):
  - ``<!-- docs-test: skip (REASON) -->``: not run; the reason is printed and must be given.
    A block skipped as ``installs`` must install something (pip, venv, uv, pythonfmu deploy,
    .ci/run), so a reason cannot hide a block that would simply fail.
  - ``<!-- docs-test: shorten COMMAND --option VALUE ... -->``: each ``spacerobot COMMAND`` (or
    a program named COMMAND, e.g. ``ecos_bin/ecos``) of the block runs with these options
    (replacing the block's own values). Only options the page itself shows may be used, so
    the shortened run is one a reader could make.
  - ``<!-- docs-test: file NAME -->``: the block (of any language) is written to NAME in the
    working folder, for the blocks after it (a study file a command reads).
* every path of the repository a page names in backticks (``tests/...``, ``benchmarks/...``,
  ``docs/...``, the packages' files, ``.ci/run``) exists, every ``tests/x.py::test_y`` names
  a test of that file, and every relative link points to a file.
* README's test command is .ci/run's, byte for byte.
"""
from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md"] + sorted((REPO / "docs").glob("*.md"))
RUN_LANGS = {"sh", "bash", "console", "python"}
MARKER = re.compile(r"^<!--\s*docs-test:\s*(.*?)\s*-->\s*$")
INSTALLS = re.compile(r"pip install|python3? -m venv|uv pip|pythonfmu deploy|\.ci/run")
TIMEOUT = 600                       # seconds per page, all its blocks
TOP = ("tests/", "benchmarks/", "docs/", "orchestrator/", "fmu_plant/", "fmu_controller/",
       "fmu_runtime/", "build/", ".ci/")


@dataclass
class Block:
    page: Path
    line: int                       # 1-based line of the opening fence
    lang: str
    text: str
    markers: list[str] = field(default_factory=list)

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(REPO)}:{self.line}"


def blocks(page: Path) -> list[Block]:
    """The fenced blocks of a page with the docs-test markers right before each."""
    lines = page.read_text().splitlines()
    out, k = [], 0
    while k < len(lines):
        m = re.match(r"^(\s*)```(\w*)\s*$", lines[k])
        if not m:
            k += 1
            continue
        indent, lang, start = m.group(1), m.group(2), k
        markers, j = [], k - 1
        while j >= 0 and MARKER.match(lines[j].strip()):
            markers.insert(0, MARKER.match(lines[j].strip()).group(1))
            j -= 1
        k += 1
        body = []
        while k < len(lines) and lines[k].strip() != "```":
            line = lines[k]
            body.append(line[len(indent):] if line.startswith(indent) else line.lstrip())
            k += 1
        out.append(Block(page, start + 1, lang, "\n".join(body) + "\n", markers))
        k += 1
    return out


def _shorten(text: str, command: str, options: list[str]) -> str:
    """Every ``spacerobot COMMAND ...`` line with ``options`` (pairs) set."""
    pairs = list(zip(options[0::2], options[1::2]))
    out = []
    for line in text.splitlines():
        code, hash_, comment = line.partition(" #")
        words = code.split()
        if words and ((words[0] == "spacerobot" and words[1:2] == [command])
                      or command in [Path(w).name for w in words[:2]]):
            for opt, value in pairs:
                if opt in words:
                    words[words.index(opt) + 1] = value
                else:
                    words += [opt, value]
            line = " ".join(words) + hash_ + comment
        out.append(line)
    return "\n".join(out) + "\n"


def _script(block: Block, page_text: str) -> tuple[str | None, str]:
    """(what to run, or None; the reason when not run), after the block's markers."""
    text = block.text
    for marker in block.markers:
        kind, _, rest = marker.partition(" ")
        if kind == "skip":
            reason = rest.strip().strip("()").strip()
            assert reason, f"{block.where}: a skip marker needs a reason in parentheses"
            if reason.startswith("installs"):
                assert INSTALLS.search(text), f"{block.where}: skipped as installs, installs nothing"
            return None, reason
        if kind == "shorten":
            words = shlex.split(rest)
            command, options = words[0], words[1:]
            assert options and len(options) % 2 == 0, f"{block.where}: shorten COMMAND --opt VALUE ..."
            assert re.search(rf"(spacerobot |/|^){re.escape(command)} ", text, re.M), \
                f"{block.where}: no '{command}' command to shorten"
            for opt in options[0::2]:
                shown = page_text.replace(f"<!-- docs-test: {marker} -->", "")
                assert opt in shown, f"{block.where}: {opt} is not an option the page shows"
            text = _shorten(text, command, options)
        elif kind != "file":
            raise AssertionError(f"{block.where}: unknown docs-test marker {marker!r}")
    if block.lang == "console":
        text = "\n".join(line[2:] for line in text.splitlines() if line.startswith("$ ")) + "\n"
    return text, ""


def not_run() -> list[str]:
    """'page:line: reason' of every block a skip marker keeps from running (printed at the end
    of a test session that includes this file, see conftest.py)."""
    out = []
    for page in PAGES:
        for block in blocks(page):
            for marker in block.markers:
                if marker.startswith("skip"):
                    out.append(f"{block.where}: {marker[4:].strip().strip('()')}")
    return out


def _env(work: Path, build: Path) -> dict:
    env = dict(os.environ)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env["SPACEROBOT_BUILD_DIR"] = str(build)
    env["MPLBACKEND"] = "Agg"
    env.pop("PYTHONPATH", None)
    return env


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(REPO)) for p in PAGES])
def test_page_blocks_run(page, build_dir_both, tmp_path):
    """Every shell and Python block of the page runs and exits 0 (markers above)."""
    page_text = page.read_text()
    work = tmp_path / "work"
    work.mkdir()
    build = work / "build"
    shutil.copytree(build_dir_both, build)       # a copy: a page's `spacerobot build` writes here
    (work / "benchmarks").symlink_to(REPO / "benchmarks", target_is_directory=True)
    env = _env(work, build)
    ran, skipped = [], []
    for block in blocks(page):
        for marker in block.markers:
            if marker.startswith("file "):
                (work / marker[5:].strip()).write_text(block.text)
        if block.lang not in RUN_LANGS:
            continue
        script, reason = _script(block, page_text)
        if script is None:
            skipped.append(f"{block.where}: not run: {reason}")
            continue
        if block.lang == "python":
            argv = [sys.executable, "-c", script]
        else:
            argv = ["bash", "-e", "-o", "pipefail", "-c", script]
        t0 = time.monotonic()
        r = subprocess.run(argv, cwd=work, env=env, capture_output=True, text=True,
                           timeout=TIMEOUT)
        print(f"{block.where}: {time.monotonic() - t0:.1f} s")
        assert r.returncode == 0, (f"{block.where} exited {r.returncode}:\n{script}\n"
                                   f"--- stdout\n{r.stdout[-2000:]}\n--- stderr\n{r.stderr[-3000:]}")
        ran.append(block.where)
    for line in skipped:
        print(line)
    print(f"{page.relative_to(REPO)}: {len(ran)} blocks run, {len(skipped)} not run")


def _named_paths(text: str) -> list[str]:
    """Repository paths named in backticks (``tests/x.py``, ``tests/x.py::test_y``, ...)."""
    found = []
    for span in re.findall(r"`([^`\n]+)`", text):
        for word in span.split():
            word = word.strip("(),;.'\"")
            if word.startswith(TOP) and "<" not in word and "*" not in word and "$" not in word:
                found.append(word)
    return found


def _generated(path: str) -> bool:
    """A build product or an output, not a file of the repository."""
    return path.endswith((".fmu", ".so", ".ssp")) or path.startswith(("build/fmi3", "build/lib"))


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(REPO)) for p in PAGES])
def test_page_names_existing_files_and_tests(page):
    text = page.read_text()
    missing = []
    for word in _named_paths(text):
        path, _, test = word.partition("::")
        if "::" not in word and re.match(r"^[\w./-]+\.\w+:\w", path):
            path = path.split(":", 1)[0]            # file.py:function
        path = path.rstrip("/")
        if _generated(path) or path in ("build",):
            continue
        if not (REPO / path).exists():
            missing.append(word)
        elif test:
            name = re.sub(r"\[.*\]$", "", test.split("::")[-1])
            if not re.search(rf"^\s*(async )?def {re.escape(name)}\(", (REPO / path).read_text(), re.M):
                missing.append(word)
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if target.startswith(("http://", "https://", "#", "mailto:")):
            continue
        if not (page.parent / target.split("#")[0]).exists():
            missing.append(target)
    assert not missing, f"{page.relative_to(REPO)} names what does not exist: {missing}"


def test_readme_test_command_is_ci_runs():
    """README's test command is the line .ci/run runs after its marker, byte for byte."""
    ci = (REPO / ".ci" / "run").read_text().splitlines()
    marker = next(k for k, line in enumerate(ci) if "README's test command (keep identical)" in line)
    command = ci[marker + 1]
    readme_lines = [line for b in blocks(REPO / "README.md") if b.lang in ("sh", "bash")
                    for line in b.text.splitlines()]
    assert command in readme_lines, f"README has no block line equal to .ci/run's: {command}"


def test_markers_attach_to_blocks():
    """A docs-test marker is only ever right before a block (else it steers nothing)."""
    stray = []
    for page in PAGES:
        lines = page.read_text().splitlines()
        for k, line in enumerate(lines):
            if MARKER.match(line.strip()):
                nxt = next((x for x in lines[k + 1:] if not MARKER.match(x.strip())), "")
                if not nxt.strip().startswith("```"):
                    stray.append(f"{page.relative_to(REPO)}:{k + 1}")
    assert not stray, f"markers not followed by a block: {stray}"
