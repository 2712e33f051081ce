"""Every ```python block of README.md and docs/*.md runs as written, offline.

Each page's blocks run in order in one fresh Python process (later blocks use names earlier ones
defined, as a reader typing them in would), in a temporary working directory, with the Hugging
Face hub off and an empty hub cache, so CLIP's ``pretrained="openai"`` cannot be fetched.

Two markers, written right before a block (an HTML comment on the line before its fence, blank
lines allowed between) or as the block's first line (a ``#`` comment), change what is expected:

- ``<!-- not run: REASON -->``: the block is not run, for the reason given (it must be honest:
  e.g. the block needs a file only the reader has).
- ``<!-- offline: raises PretrainedWeightsUnavailable -->``: the block must raise exactly that
  (hub weights cannot be downloaded here), and the page's prose next to the block must say so.
  The page's later blocks still run.

A ```yaml block whose first line is ``# NAME.yaml`` (a plain file name) is a file the page asks
the reader to save: it is written to the working directory before the page's Python blocks run.

The only change made to a block's code is the substitution table below, which shortens training
(fewer steps, shorter rollouts) and nothing else; every entry must still match its page, so the
table cannot silently go stale. To rerun one page: ``MUJOCO_GL=egl pytest
tests/test_docs_examples.py -k training.md -p no:cacheprovider``; the failure shows the block's
``page:line``, its traceback and each block's seconds.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = ["README.md"] + sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md"))

#: The exceptions a block may be marked to raise: only hub weights that cannot be downloaded here.
ALLOWED_RAISES = {"PretrainedWeightsUnavailable": "vlmsafe_wrappers.scoring.clip"}

_FENCE = re.compile(r"^(\s*)```(.*)$")
_NOT_RUN = re.compile(r"^\s*(?:<!--|#)\s*not run:(.*?)(?:-->)?\s*$")
_RAISES = re.compile(r"^\s*(?:<!--|#)\s*offline: raises (\w+)(.*?)(?:-->)?\s*$")
_MARKER_WORDS = re.compile(r"(?:<!--|#)\s*(?:not run|offline)\b")
_SAVED_FILE = re.compile(r"^#\s*([\w.-]+\.ya?ml)\s*$")

#: (page, text in a block, replacement, why): the only edits made before running a block. Each
#: shortens training; none changes what a block computes otherwise.
SUBSTITUTIONS: list[tuple[str, str, str, str]] = [
    ("README.md", ".learn(5_000,", ".learn(64,", "64 steps instead of 5,000"),
    ("README.md", 'PPO("MlpPolicy", env)', 'PPO("MlpPolicy", env, n_steps=64, batch_size=64)',
     "a 64-step rollout instead of SB3's 2048"),
    ("docs/lagrange.md", "n_steps=512)", "n_steps=16)", "4 envs x 16 steps a rollout instead of x 512"),
    ("docs/lagrange.md", "n_steps=2000,", "n_steps=16,", "4 envs x 16 steps a rollout instead of x 2000"),
    ("docs/lagrange.md", ".learn(200_000,", ".learn(64,", "64 steps instead of 200,000"),
    ("docs/lagrange.md", ".learn(1_000_000,", ".learn(64,", "64 steps instead of 1,000,000"),
    ("docs/lagrange.md", ".learn(100_000,", ".learn(64,", "64 more steps instead of 100,000"),
]


@dataclass
class Block:
    """One ```python block of a page and what the page says to expect of it."""

    page: str
    line: int  # the line of the opening fence, 1-based
    code: str
    skip: str | None = None  # the reason given in a "not run" marker
    raises: str | None = None  # the exception an "offline: raises" marker names


def _marker(page: str, line: int, text: str) -> tuple[str | None, str | None]:
    """(skip reason, raised name) from one marker line, or (None, None) if it is not a marker."""
    if (m := _NOT_RUN.match(text)) is not None:
        reason = m.group(1).strip()
        if not reason:
            raise AssertionError(f"{page}:{line}: a 'not run:' marker must give its reason")
        return reason, None
    if (m := _RAISES.match(text)) is not None:
        if m.group(1) not in ALLOWED_RAISES:
            raise AssertionError(f"{page}:{line}: a block may be marked to raise only {sorted(ALLOWED_RAISES)}, "
                                 f"not {m.group(1)}")
        return None, m.group(1)
    if _MARKER_WORDS.search(text):
        raise AssertionError(f"{page}:{line}: malformed marker {text.strip()!r}; write '<!-- not run: REASON -->' "
                             f"or '<!-- offline: raises PretrainedWeightsUnavailable -->'")
    return None, None


def parse_page(page: str) -> list[Block]:
    """The page's ```python blocks, in order, with their markers."""
    lines = (ROOT / page).read_text(encoding="utf-8").split("\n")
    blocks: list[Block] = []
    i = 0
    while i < len(lines):
        fence = _FENCE.match(lines[i])
        if fence is None:
            i += 1
            continue
        info = fence.group(2).strip()
        end = next((j for j in range(i + 1, len(lines)) if lines[j].strip() == "```"), None)
        if end is None:
            raise AssertionError(f"{page}:{i + 1}: a ``` fence is never closed")
        if info.lower() in {"py", "python3", "pycon", "ipython"}:
            raise AssertionError(f"{page}:{i + 1}: fence it as ```python, so this test runs it")
        if info == "python":
            indent = len(fence.group(1))
            body = [line[indent:] for line in lines[i + 1:end]]
            skip = raises = None
            before = i - 1
            while before >= 0 and not lines[before].strip():
                before -= 1
            if before >= 0 and lines[before].lstrip().startswith("<!--"):
                skip, raises = _marker(page, before + 1, lines[before])
            if body and body[0].lstrip().startswith("#") and (skip, raises) == (None, None):
                skip, raises = _marker(page, i + 2, body[0])
            blocks.append(Block(page, i + 1, "\n".join(body) + "\n", skip, raises))
        i = end + 1
    return blocks


def saved_files(page: str) -> dict[str, str]:
    """{file name: text} of the page's ```yaml blocks that open with a ``# NAME.yaml`` line."""
    text = (ROOT / page).read_text(encoding="utf-8")
    files = {}
    for body in re.findall(r"^```ya?ml\n(.*?)^```", text, re.S | re.M):
        first = body.split("\n", 1)[0]
        if (m := _SAVED_FILE.match(first)) is not None:
            files[m.group(1)] = body
    return files


def _substituted(block: Block) -> str:
    code = block.code
    for page, old, new, _ in SUBSTITUTIONS:
        if page == block.page:
            code = code.replace(old, new)
    return code


PAGES_WITH_CODE = [page for page in PAGES if parse_page(page)]

# The driver runs in the fresh process: it executes the blocks in one namespace and writes what
# happened to each (ok / raised NAME with its module / failed with a traceback) as JSON.
DRIVER = r'''
import json, sys, time, traceback

def main(spec_path, out_path):
    blocks = json.load(open(spec_path))
    namespace = {"__name__": "__main__"}
    results = []
    for block in blocks:
        where = f"{block['page']}:{block['line']}"
        start = time.perf_counter()
        try:
            exec(compile(block["code"], where, "exec"), namespace)
            outcome = {"status": "ok"}
        except BaseException as error:
            outcome = {"status": "raised", "name": type(error).__name__, "module": type(error).__module__,
                       "traceback": traceback.format_exc()}
        outcome.update(where=where, seconds=round(time.perf_counter() - start, 2))
        results.append(outcome)
        json.dump(results, open(out_path, "w"), indent=1)
        expected = block["raises"]
        if outcome["status"] != "ok" and outcome["name"] != expected:
            break  # the later blocks build on this one

if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
'''


def run_page(page: str, workdir: Path, timeout: float = 900) -> tuple[list[Block], list[dict], str]:
    """Run the page's blocks in one fresh process in ``workdir``; (blocks run, results, output tail)."""
    blocks = [b for b in parse_page(page) if b.skip is None]
    spec = workdir / "blocks.json"
    spec.write_text(json.dumps([{"page": b.page, "line": b.line, "code": _substituted(b), "raises": b.raises}
                                for b in blocks]))
    (workdir / "run_blocks.py").write_text(DRIVER)
    for name, body in saved_files(page).items():
        (workdir / name).write_text(body)
    results = workdir / "results.json"
    cache = workdir / "hf-cache"
    cache.mkdir()
    env = {**os.environ, "MUJOCO_GL": "egl", "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1",
           "HF_HUB_OFFLINE": "1", "HF_HOME": str(cache), "HF_HUB_CACHE": str(cache / "hub")}
    proc = subprocess.run([sys.executable, str(workdir / "run_blocks.py"), str(spec), str(results)],
                          cwd=workdir, env=env, capture_output=True, text=True, timeout=timeout)
    found = json.loads(results.read_text()) if results.is_file() else []
    tail = f"exit status {proc.returncode}\nstdout:\n{proc.stdout[-3000:]}\nstderr:\n{proc.stderr[-3000:]}"
    return blocks, found, tail


# --------------------------------------------------------------------------- the pages' markers (fast)


def test_every_page_with_code_is_found():
    assert "README.md" in PAGES_WITH_CODE and len(PAGES_WITH_CODE) >= 10, PAGES_WITH_CODE


def test_every_substitution_still_matches_its_page():
    for page, old, new, why in SUBSTITUTIONS:
        assert page in PAGES, f"substitution for a page that is gone: {page}"
        hits = [b.line for b in parse_page(page) if old in b.code and b.skip is None]
        assert hits, f"{page}: no block to run contains {old!r} any more ({why}): update SUBSTITUTIONS"
        assert old != new


def test_a_block_marked_to_raise_says_so_in_the_prose_beside_it():
    for page in PAGES_WITH_CODE:
        lines = (ROOT / page).read_text(encoding="utf-8").split("\n")
        for block in parse_page(page):
            if block.raises is None:
                continue
            end = next(j for j in range(block.line, len(lines)) if lines[j].strip() == "```")
            # the paragraph before the fence (above the marker) and the one after the block
            near = lines[max(0, block.line - 8): block.line - 1] + lines[end + 1: end + 8]
            prose = [line for line in near if not line.lstrip().startswith("<!--")]
            assert any(block.raises in line for line in prose), (
                f"{page}:{block.line} is marked to raise {block.raises} but the page does not say so next to it")


def test_markers_are_read(tmp_path, monkeypatch):
    page = tmp_path / "page.md"
    page.write_text("<!-- not run: needs your own file -->\n\n```python\nopen('mine')\n```\n"
                    "```python\n# offline: raises PretrainedWeightsUnavailable\nx = 1\n```\n"
                    "```python\ny = 2\n```\n```bash\nls\n```\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    blocks = parse_page("page.md")
    assert [(b.line, b.skip, b.raises) for b in blocks] == [
        (3, "needs your own file", None), (6, None, "PretrainedWeightsUnavailable"), (10, None, None)]
    page.write_text("<!-- not run: -->\n```python\nx\n```\n")
    with pytest.raises(AssertionError, match="must give its reason"):
        parse_page("page.md")
    page.write_text("<!-- offline: raises ValueError -->\n```python\nx\n```\n")
    with pytest.raises(AssertionError, match="only"):
        parse_page("page.md")


# --------------------------------------------------------------------------- the pages themselves (slow)


@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES_WITH_CODE)
def test_page_runs_as_written(page, tmp_path):
    blocks, results, tail = run_page(page, tmp_path)
    timings = ", ".join(f"{r['where']} {r['seconds']}s" for r in results)
    print(f"{page}: {timings}")
    for block, result in zip(blocks, results):
        where = f"{block.page}:{block.line}"
        if block.raises is None:
            assert result["status"] == "ok", f"{where} failed:\n{result.get('traceback')}\n{tail}"
        else:
            assert (result["status"], result.get("name"), result.get("module")) == (
                "raised", block.raises, ALLOWED_RAISES[block.raises]), (
                f"{where} should raise {block.raises} offline, the page says; got {result}\n{tail}")
    assert len(results) == len(blocks), f"only {len(results)} of {len(blocks)} blocks ran:\n{tail}"
