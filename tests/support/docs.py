"""The commands and examples the documents show: the README's example, the commands of every
tracked Markdown file with their optional parts and alternatives, and a copy of the
distribution's sources (the wheel is built from it, never from the checkout)."""
from __future__ import annotations

import re
import shlex
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional

from support import ROOT

#: what the wheel is built from (the rest of the checkout is not part of the distribution)
SOURCES = ["codegen", "templates", "runtime_c", "sim", "scenarios", "examples", "pyproject.toml", "README.md"]
#: first words of a command
PROGRAMS = ("make", "python", "python3", "pip", "cargo", ".venv/bin/python")
#: placeholder words and what they become
PLACEHOLDERS = {"N": "1", "S": "1.0", "M": "0.0", "R": "0.0", "SCENARIO": "cylinder", "K": "2", "V": "0.05",
                "T": "60", "ADDRESS": "tcp://127.0.0.1:8786", "SEED": "1"}


@dataclass
class Command:
    """One command in a document, with the output the document says it prints (if it says so)."""
    text: str
    source: str
    prints: Optional[str] = None


def _is_command(text: str) -> bool:
    t = text.split()
    if len(t) < 2:
        return False
    return t[0] in PROGRAMS or (t[0].startswith("generated/") and t[0].endswith("_server"))


def doc_files() -> List[Path]:
    """The tracked Markdown files (every Markdown file when this is not a git checkout)."""
    r = subprocess.run(["git", "ls-files", "*.md"], cwd=ROOT, capture_output=True, text=True)
    files = [ROOT / f for f in r.stdout.split()] if r.returncode == 0 else []
    return files or sorted(p for p in ROOT.rglob("*.md") if ".venv" not in p.parts and "target" not in p.parts)


def doc_commands() -> List[Command]:
    """Every command the documents show (shell blocks, indented blocks, inline code), once each."""
    out: List[Command] = []
    for path in doc_files():
        text = path.read_text()
        src = str(path.relative_to(ROOT))
        for m in re.finditer(r"^```(?:sh|bash|shell|console)\n(.*?)^```\n", text, re.S | re.M):
            prints = re.match(r"\s*prints `([^`]*)`", text[m.end():])
            for line in m.group(1).replace("\\\n", " ").splitlines():
                if line.strip() and not line.lstrip().startswith("#"):
                    out.append(Command(line.strip(), src, prints.group(1) if prints else None))
        body = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
        for line in body.replace("\\\n", " ").splitlines():
            if line.startswith("    ") and _is_command(line.strip()):
                out.append(Command(re.sub(r"\s+#.*$", "", line.strip()), src))
        for m in re.finditer(r"`([^`\n]+)`", body):
            if _is_command(m.group(1)):
                out.append(Command(m.group(1), src))
    seen, unique = set(), []
    for c in out:
        if c.text not in seen:
            seen.add(c.text)
            unique.append(c)
    return unique


def _alternatives(tok: str) -> List[str]:
    """`a|b|c` -> [a, b, c]; `KEY=a|b` -> [KEY=a, KEY=b]."""
    if "|" not in tok or tok.startswith("{"):
        return [tok]
    first, *rest = tok.split("|")
    key = first.split("=", 1)[0] + "=" if "=" in first else ""
    return [first] + [key + r for r in rest]


def variants(text: str) -> List[List[str]]:
    """Argument lists: optional [...] parts left out, then put in; each alternative of a|b once."""
    opt = re.findall(r"\[([^\]]*)\]", text)
    bare = re.sub(r"\s*\[[^\]]*\]", "", text)
    full = re.sub(r"\[([^\]]*)\]", r"\1", text)
    out = []
    for t in ([bare, full] if opt else [full]):
        toks = shlex.split(t)
        alts = [_alternatives(tok) for tok in toks]
        for i in range(max(len(a) for a in alts)):
            v = [a[min(i, len(a) - 1)] for a in alts]
            if v not in out:
                out.append(v)
    return out


def readme_example() -> str:
    """The first python block of README.md's section "A problem in the DSL", as printed."""
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## A problem in the DSL\n", 1)[1]
    m = re.search(r"```python\n(.*?)```", section, re.S)
    assert m, "README.md: no python block in 'A problem in the DSL'"
    return m.group(1)


def copy_sources(dst: Path) -> Path:
    """The distribution's sources copied to dst (a build there leaves the checkout untouched)."""
    for name in SOURCES:
        s = ROOT / name
        if s.is_dir():
            shutil.copytree(s, dst / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(s, dst / name)
    return dst
