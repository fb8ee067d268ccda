"""Docs as tests: every shell command shown in README.md and docs/*.md is checked, so the manual
cannot drift from the code.

A command is a line of a fenced ``sh``/``bash``/``shell``/``console`` block (in ``console`` only
the lines after a ``$`` prompt) or of an indented block whose first word is a program
(``.venv/bin/…``, ``python3``, ``fmpy`` …); a trailing ``\\`` continues it. Every command must
parse as shell (``bash -n``). Then, per simple command:

- ``python3 dev.py X …``: X is in dev.py's command table and the rest parses with what X runs;
- ``python -m M …`` / ``python script.py …``: M imports (the script exists) and its real argparse
  parser accepts the arguments; the job itself never runs (tests/docs_parse.py stops it after
  the parse);
- ``.venv/bin/X …`` (or ``*/bin/X``, or a bare project console script): X is a console script of
  pyproject.toml or a program installed in .venv, and its parser accepts the arguments;
- every file a command names exists, or is something the project's commands produce (an FMU or
  SSP package the build writes under build/, or one the page says an earlier command writes there,
  anything under results/), or is an output the command writes;
  placeholders (``path/to/…``, ``<…>``, ``~``, ``$VAR``, ``BEFORE_DIR``) are not files;
- a usage synopsis (``X [--option] [FILE]``) is checked for its program only;
- other programs (``export``, ``git``, ``fmusim`` …), and programs whose command line is not
  argparse's (they could not be stopped before the job), are only parsed as shell.

``fmpy info`` / ``fmpy validate`` of a built FMU really run. ``python`` blocks must compile and
import only what is installed. A failure names file:line and the command.
"""
from __future__ import annotations

import ast
import importlib.util
import json
import re
import shlex
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
VENV_BIN = Path(sys.executable).parent
SHELL_LANGS = {"sh", "bash", "shell", "console", "zsh"}
# the first word of a command line in an indented block (other indented blocks are text)
PROGRAM = re.compile(r"^(\$ )?([\w.~-]*/)*(python3?(\.\d+)?|pip3?|fmpy|rigidfmu-[\w-]+|export|cd|git|dask|"
                     r"sbatch|srun|scancel|squeue|cc|gcc|make|fmusim|fmuCheck[\w.]*|OMSimulator)(\s|$)")
OUTPUT_OPTIONS = {"--out", "--output-file", "--dest", "-o", "--result_dir", "--out-dir"}
FILE_SUFFIXES = (".fmu", ".ssp", ".py", ".csv", ".json", ".md", ".c", ".toml", ".txt", ".parquet", ".ssd")
PRODUCED_DIRS = ("build", "results")


@dataclass(frozen=True)
class Shown:
    """A command as the manual shows it (continuation lines joined)."""
    doc: Path
    line: int
    text: str

    def where(self) -> str:
        return f"{self.doc.relative_to(ROOT)}:{self.line}: {self.text}"


# --- finding the commands --------------------------------------------------------------------

def _join_continued(lines: list[tuple[int, str]]) -> list[tuple[int, str]]:
    out: list[tuple[int, str]] = []
    pending: tuple[int, str] | None = None
    for number, text in lines:
        if pending is not None:
            number, text = pending[0], pending[1] + " " + text.strip()
            pending = None
        if text.rstrip().endswith("\\"):
            pending = (number, text.rstrip()[:-1].rstrip())
            continue
        out.append((number, text.strip()))
    if pending is not None:
        out.append(pending)
    return out


def shell_commands(doc: Path, text: str | None = None) -> list[Shown]:
    """Every command shown in a markdown file (its fenced shell blocks and indented command blocks)."""
    lines = (doc.read_text() if text is None else text).splitlines()
    found: list[tuple[int, str]] = []
    fence: str | None = None
    lang = ""
    block: list[tuple[int, str]] = []
    previous_blank = True
    for number, line in enumerate(lines, 1):
        stripped = line.strip()
        if fence is None:
            m = re.match(r"^(`{3,}|~{3,})\s*([\w+-]*)", stripped)
            if m:
                fence, lang, block = m.group(1), m.group(2).lower(), []
                continue
            if line.startswith("    ") and stripped and (previous_blank or block):
                block.append((number, stripped))
                continue
            if block:                            # the end of an indented block
                found += [(n, t) for n, t in _join_continued(block) if PROGRAM.match(t)]
                block = []
            previous_blank = not stripped
            continue
        if stripped.startswith(fence):           # the end of a fenced block
            if lang in SHELL_LANGS:
                if lang == "console":
                    block = [(n, t[2:]) for n, t in block if t.startswith("$ ")]
                found += [(n, t) for n, t in _join_continued(block) if t and not t.startswith("#")]
            fence, block, previous_blank = None, [], True
            continue
        block.append((number, stripped))
    if block and fence is None:
        found += [(n, t) for n, t in _join_continued(block) if PROGRAM.match(t)]
    return [Shown(doc, n, t.removeprefix("$ ")) for n, t in found]


def python_blocks(doc: Path) -> list[tuple[int, str]]:
    text = doc.read_text()
    return [(text[:m.start()].count("\n") + 2, m.group(1))
            for m in re.finditer(r"^ *```python\n(.*?)^ *```", text, re.M | re.S)]


# --- what the project provides ---------------------------------------------------------------

def console_scripts() -> dict[str, str]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"].get("scripts", {})


def dev_commands() -> dict[str, dict]:
    """dev.py's command table (the dict literal named ``commands``), as targets: what each
    command runs, ``{"kind": "module" | "script", "name": ...}``."""
    tree = ast.parse((ROOT / "dev.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and isinstance(node.value, ast.Dict):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any(isinstance(t, ast.Name) and t.id.lower() == "commands" for t in targets):
                table = {}
                for key, value in zip(node.value.keys, node.value.values):
                    assert isinstance(key, ast.Constant) and isinstance(value, ast.List)
                    parts = value.elts
                    words = [p.value if isinstance(p, ast.Constant) else None for p in parts]
                    if "-m" in words and words.index("-m") + 1 < len(words):
                        table[key.value] = dict(kind="module", name=words[words.index("-m") + 1])
                    else:                        # str(ROOT / "a" / "b.py"): the script's path
                        consts = [c.value for c in ast.walk(parts[0])
                                  if isinstance(c, ast.Constant) and isinstance(c.value, str)]
                        table[key.value] = dict(kind="script", name=str(ROOT.joinpath(*consts)))
                return table
    raise AssertionError("dev.py has no command table (a dict named commands)")


def build_products() -> set[str]:
    """The file names of what the build writes under build/: every FMU and the SSP package."""
    names = {"Detumble.ssp"}
    for module in ("rigidfmu_build.build", "fmu_build"):
        if importlib.util.find_spec(module.split(".")[0]) is not None:
            build = importlib.import_module(module)
            names |= {f"{m}.fmu" for m in build.MODELS}
            break
    return names


def entry_of_installed(program: str) -> str | None:
    """``module:function`` of a console script installed in .venv/bin (its generated launcher)."""
    launcher = VENV_BIN / program
    if not launcher.is_file():
        return None
    m = re.search(r"^from ([\w.]+) import (\w+)", launcher.read_text(errors="replace"), re.M)
    return f"{m.group(1)}:{m.group(2)}" if m else None


# --- checking one command --------------------------------------------------------------------

def simple_commands(text: str) -> list[list[str]]:
    """The simple commands of a shell line (split at ; && || |), without comments and leading
    VAR=value assignments."""
    lexer = shlex.shlex(text, posix=True, punctuation_chars=";&|")
    lexer.whitespace_split = True
    lexer.commenters = "#"
    commands: list[list[str]] = [[]]
    for token in lexer:
        if set(token) <= set(";&|"):
            commands.append([])
        else:
            commands[-1].append(token)
    out = []
    for words in commands:
        while words and re.match(r"^[A-Za-z_]\w*=", words[0]):
            words = words[1:]
        if words:
            out.append(words)
    return out


def is_placeholder(token: str) -> bool:
    return (token.startswith(("~", "/", "$")) or any(s in token for s in ("<", ">", "path/to", "*", "://", "…"))
            or re.search(r"(^|/)[A-Z][A-Z0-9_]+(/|$)", token) is not None)


def path_problems(args: list[str], products: set[str]) -> list[str]:
    problems = []
    for i, token in enumerate(args):
        if token.startswith("-") or "=" in token or is_placeholder(token):
            continue
        if i > 0 and args[i - 1] in OUTPUT_OPTIONS:
            continue                               # what the command writes
        if not ("/" in token or token.endswith(FILE_SUFFIXES)) or re.match(r"^[\d.e+-]+$", token):
            continue
        if token.split("/")[0] in PRODUCED_DIRS:
            if token.endswith((".fmu", ".ssp")) and Path(token).name not in products:
                problems.append(f"{token}: the build writes no such file (it writes {', '.join(sorted(products))})")
            continue
        if "/" not in token and not (ROOT / token).exists():
            continue                               # a bare file name: the user's own file
        if not (ROOT / token).exists():
            problems.append(f"{token}: no such file in the project")
    return problems


def targets_of(words: list[str], scripts: dict[str, str], dev: dict[str, dict],
               products: set[str]) -> tuple[list[dict], list[str]]:
    """What to parse for one simple command, and the problems found without parsing."""
    program, args = words[0], words[1:]
    name = program.rsplit("/", 1)[-1]
    if re.fullmatch(r"python3?(\.\d+)?", name):
        if args[:1] == ["dev.py"]:
            if len(args) < 2 or args[1] not in dev:
                return [], [f"dev.py has no command {args[1:2]}: it has {', '.join(dev)}"]
            target = dev[args[1]]
            rest = args[2:]
            if target["name"] == "pytest" or args[1] == "test":
                return [], path_problems([a for a in rest if a != "--quick"], products)
            if target["kind"] == "module" and not _uses_argparse(target["name"]):
                return [], []
            return [dict(target, argv=rest)], []
        if args[:1] == ["-m"] and len(args) >= 2:
            module, rest = args[1], args[2:]
            if module in ("venv", "pip", "build", "pytest", "ruff", "mypy"):
                return [], []                      # tools of their own, not the project's commands
            if importlib.util.find_spec(module.split(".")[0]) is None or not _module_exists(module):
                return [], [f"no module {module}"]
            return ([dict(kind="module", name=module, argv=rest)] if _uses_argparse(module) else []), []
        if args[:1] == ["-c"] and len(args) >= 2:
            return [], _code_problems(args[1])
        if args and args[0].endswith(".py"):
            script = ROOT / args[0]
            if not script.is_file():
                return [], [f"{args[0]}: no such script"]
            uses = "argparse" in script.read_text(errors="replace")
            return ([dict(kind="script", name=str(script), argv=args[1:])] if uses else []), []
        return [], []
    if "/" in program and not program.startswith(".venv/") and name not in scripts:
        return [], []                              # another environment's program
    if name in ("pip", "pip3"):
        return [], []                              # pip's own command line, not the project's
    if "/" in program or name in scripts or name == "fmpy":
        entry = scripts.get(name) or entry_of_installed(name)
        if entry is None:
            return [], [f"{program}: not a console script of pyproject.toml nor installed in .venv"]
        if not _uses_argparse(entry.partition(":")[0]):
            return [], []
        return [dict(kind="entry", name=entry, prog=name, argv=args)], []
    return [], []                                  # another program: parsed as shell only


def _uses_argparse(module: str) -> bool:
    """Whether a module's command line is argparse's (only those are parsed without running the
    job; a program with another parser, e.g. click's, is only checked to exist)."""
    try:
        spec = importlib.util.find_spec(module)
        if spec is not None and spec.submodule_search_locations:       # a package: its __main__
            spec = importlib.util.find_spec(module + ".__main__")
    except ImportError:
        return False
    return bool(spec and spec.origin and spec.origin.endswith(".py")
                and "argparse" in Path(spec.origin).read_text(errors="replace"))


def _module_exists(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ImportError:
        return False


def _code_problems(code: str) -> list[str]:
    """Python code must compile, and its imports must work as a user runs it from the project's
    folder (a module that moved fails here)."""
    try:
        tree = ast.parse(code)
    except SyntaxError as exc:
        return [f"python code does not compile: {exc}"]
    imports = [ast.unparse(node) for node in ast.walk(tree)
               if isinstance(node, ast.Import) or (isinstance(node, ast.ImportFrom) and not node.level)]
    if not imports:
        return []
    done = subprocess.run([sys.executable, "-c", "\n".join(imports)], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    if done.returncode != 0:
        return [f"its imports fail: {(done.stderr.strip().splitlines() or ['?'])[-1]}"]
    return []


def parse_verdicts(targets: list[dict]) -> list[str | None]:
    if not targets:
        return []
    done = subprocess.run([sys.executable, str(ROOT / "tests" / "docs_parse.py")], input=json.dumps(targets),
                          capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout)


def check(shown: list[Shown]) -> dict[Shown, list[str]]:
    """The problems of every command shown (an empty list: fine)."""
    scripts, dev, products = console_scripts(), dev_commands(), build_products()
    problems: dict[Shown, list[str]] = {s: [] for s in shown}
    pending: list[tuple[Shown, dict]] = []
    for s in shown:
        # a file under build/ that the page says an earlier command writes counts as a product
        before = "\n".join(s.doc.read_text().splitlines()[:s.line - 1]) if s.doc.is_file() else ""
        written = {Path(m).name for m in re.findall(r"\bbuild/[\w./-]+\.(?:fmu|ssp)\b", before)}
        syntax = subprocess.run(["bash", "-n", "-c", s.text], capture_output=True, text=True)
        if syntax.returncode != 0:
            problems[s].append(f"not a valid shell command: {syntax.stderr.strip()}")
            continue
        for words in simple_commands(s.text):
            targets, found = targets_of(words, scripts, dev, products | written)
            problems[s] += found
            if any(w.startswith("[") for w in words):
                continue                           # a usage synopsis ([--option] [FILE]): not run
            for target in targets:
                problems[s] += path_problems(target["argv"], products | written)
                pending.append((s, target))
    for (s, target), verdict in zip(pending, parse_verdicts([t for _, t in pending])):
        if verdict:
            problems[s].append(f"{target['name']} does not take these arguments: {verdict}")
    return problems


def report(problems: dict[Shown, list[str]]) -> str:
    return "\n".join(f"{s.where()}\n    " + "\n    ".join(p) for s, p in problems.items() if p)


# --- the tests -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def all_problems() -> dict[Shown, list[str]]:
    return check([s for doc in DOCS for s in shell_commands(doc)])


@pytest.mark.parametrize("doc", DOCS, ids=[str(d.relative_to(ROOT)) for d in DOCS])
def test_every_command_shown_parses(doc, all_problems):
    bad = report({s: p for s, p in all_problems.items() if s.doc == doc})
    assert not bad, "commands in the manual that do not work:\n" + bad


def test_the_readme_shows_the_two_setup_commands_and_what_ci_runs():
    shown = {s.text.split("#")[0].strip() for s in shell_commands(ROOT / "README.md")}
    ci = [line for line in (ROOT / ".ci" / "run").read_text().splitlines()
          if line.strip() and not line.startswith(("#", "set ", "cd "))][-1]
    assert {"python3 dev.py main", "python3 dev.py test", ci} <= shown, shown


@pytest.mark.parametrize("doc", DOCS, ids=[str(d.relative_to(ROOT)) for d in DOCS])
def test_python_examples_compile_and_import_what_is_installed(doc):
    problems = [f"{doc.relative_to(ROOT)}:{line}: {p}" for line, code in python_blocks(doc)
                for p in _code_problems(code)]
    assert not problems, "\n".join(problems)


def test_links_between_pages_resolve():
    missing = []
    for doc in DOCS:
        for number, line in enumerate(doc.read_text().splitlines(), 1):
            for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", line):
                if "://" not in target and not (doc.parent / target).exists():
                    missing.append(f"{doc.relative_to(ROOT)}:{number}: {target}")
    # pages other parts of the project write in parallel are linked before they exist
    pending = {"ssp.md", "fmu-contents.md", "aarch64.md", "parameter-studies.md", "slurm.md"}
    missing = [m for m in missing if Path(m.rsplit(" ", 1)[-1]).name not in pending]
    assert not missing, "links to missing files:\n" + "\n".join(missing)


SAMPLE = """\
Text.

```sh
python3 dev.py nosuchcommand
.venv/bin/rigidfmu-build --no-such-option
.venv/bin/fmpy info build/Satelite.fmu
.venv/bin/python -m scenarios.no_such_module --help
.venv/bin/rigidfmu-validate --list    # fine
.venv/bin/rigidfmu-build [--fmi3] [--dest DIR]
```

    .venv/bin/rigidfmu-build \\
        --dest build/x --fmi3
    r' = v,   v' = −μ r/|r|³

```console
$ python3 dev.py test tests/test_no_such_file.py
some output that is no command
```

    .venv/bin/python no/such/script.py
"""


def test_the_checks_find_what_is_wrong(tmp_path):
    doc = ROOT / "docs" / "sample.md"           # a name under the project, never written
    shown = shell_commands(doc, SAMPLE)
    assert [(s.line, s.text) for s in shown] == [
        (4, "python3 dev.py nosuchcommand"), (5, ".venv/bin/rigidfmu-build --no-such-option"),
        (6, ".venv/bin/fmpy info build/Satelite.fmu"), (7, ".venv/bin/python -m scenarios.no_such_module --help"),
        (8, ".venv/bin/rigidfmu-validate --list    # fine"), (9, ".venv/bin/rigidfmu-build [--fmi3] [--dest DIR]"),
        (12, ".venv/bin/rigidfmu-build --dest build/x --fmi3"),
        (17, "python3 dev.py test tests/test_no_such_file.py"), (21, ".venv/bin/python no/such/script.py")]
    problems = check(shown)
    verdicts = {s.line: " ".join(p) for s, p in problems.items()}
    assert "dev.py has no command" in verdicts[4]
    assert "does not take these arguments" in verdicts[5] and "--no-such-option" in verdicts[5]
    assert "build/Satelite.fmu: the build writes no such file" in verdicts[6]
    assert "no module scenarios.no_such_module" in verdicts[7]
    assert verdicts[8] == "" and verdicts[9] == "" and verdicts[12] == ""
    assert "tests/test_no_such_file.py: no such file" in verdicts[17]
    assert "no/such/script.py: no such script" in verdicts[21]
    assert "docs/sample.md:4: python3 dev.py nosuchcommand" in report(problems)


def test_fmpy_info_of_a_built_fmu_runs(build_dir):
    """The cheap commands really run: every ``fmpy info`` / ``fmpy validate`` the manual shows,
    on the FMU the test run built."""
    ran = 0
    for doc in DOCS:
        for s in shell_commands(doc):
            for words in simple_commands(s.text):
                if words[0].rsplit("/", 1)[-1] == "fmpy" and words[1:2] in (["info"], ["validate"]):
                    fmu = Path(words[2])
                    local = build_dir / fmu.relative_to("build") if fmu.parts[0] == "build" else ROOT / fmu
                    done = subprocess.run([str(VENV_BIN / "fmpy"), words[1], str(local)],
                                          capture_output=True, text=True, timeout=120)
                    assert done.returncode == 0, f"{s.where()}\n{done.stdout}{done.stderr}"
                    ran += 1
    assert ran >= 1


def test_the_readme_python_examples_run(build_dir, tmp_path):
    """README's Python examples really run, from a folder whose build/ is the test run's build."""
    (tmp_path / "build").symlink_to(build_dir, target_is_directory=True)
    blocks = python_blocks(ROOT / "README.md")
    for line, code in blocks:
        done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                              timeout=300)
        assert done.returncode == 0, f"README.md:{line}: the example fails:\n{done.stderr[-2000:]}"
    assert blocks
