"""The companion as a book: a static HTML site built from the chapters the figure batch executed.

:func:`build_book` stages a Sphinx source folder under ``build/book/<profile>/source`` (the landing
page, the executed chapters, a page per results file, the API reference) and renders it with
myst-nb into ``build/book/<profile>/html`` without executing anything: the outputs are those that
``thesis-rl figures --profile <profile>`` stored in ``build/notebooks/<profile>/``.
"""

from __future__ import annotations

import importlib
import json
import os
import pkgutil
import re
import shutil
import subprocess
from collections.abc import Iterable
from pathlib import Path

from sphinx.cmd.build import build_main

import thesis_rl

from ..._io import atomic_write_text
from ...display import markdown_table
from ...paths import build_dir, check_profile, project_root
from ..batch import chapter_notebooks, environment, executed_dir

HERE = Path(__file__).resolve().parent
#: Modules of the package that the API reference leaves out: the command line, the batch and the book.
NOT_DOCUMENTED = (
    "thesis_rl.app.cli",
    "thesis_rl.app.book",
    "thesis_rl.app.notebooks",
    "thesis_rl._io",
)
#: The chapters' wings and the application: documented beside the core so that every function a
#: chapter shows links to its highlighted source.
WINGS = ("thesis_rl.car", "thesis_rl.offline", "thesis_rl.toys")
APPLICATION = ("thesis_rl.app",)
#: Cells the reader does not need: the parameters cell and the one papermill injects.
HIDDEN_TAGS = ("parameters", "injected-parameters")


class BookError(RuntimeError):
    """The book cannot be built (executed chapters missing, or Sphinx reported a problem)."""


def book_dir(profile: str) -> Path:
    """``build/book/<profile>/``: the staged source (``source/``) and the site (``html/``)."""
    return build_dir() / "book" / check_profile(profile)


# --- the executed chapters -----------------------------------------------------------------------


def executed_chapters(profile: str) -> list[Path]:
    """The executed copy of every chapter at ``profile``, in chapter order; a clear error naming
    the command that makes them when any is missing or was executed at another profile."""
    folder = executed_dir(profile)
    command = f"thesis-rl figures --profile {profile}"
    chapters = chapter_notebooks()
    missing = [nb.name for nb in chapters if not (folder / nb.name).exists()]
    if missing:
        raise BookError(
            f"the book is built from the executed chapters in {folder}, and "
            f"{len(missing)} of {len(chapters)} are missing ({', '.join(missing)}): "
            f"run `{command}` first"
        )
    paths = [folder / nb.name for nb in chapters]
    for path in paths:
        ran_at = _executed_profile(path)
        if ran_at != profile:
            raise BookError(
                f"{path} was executed at profile {ran_at!r}, not {profile!r}: run `{command}` again"
            )
    return paths


def _executed_profile(path: Path) -> str | None:
    meta = json.loads(path.read_text()).get("metadata", {})
    return meta.get("papermill", {}).get("parameters", {}).get("PROFILE")


def source_link_target(obj_path: str) -> str:
    """The book's page of highlighted source for ``thesis_rl.mod.sub.Qual.name``, with its anchor
    (the module pages of ``sphinx.ext.viewcode``)."""
    parts = obj_path.split(".")
    for i in range(len(parts) - 1, 0, -1):
        module = ".".join(parts[:i])
        try:
            importlib.import_module(module)
        except ImportError:
            continue
        qualname = ".".join(parts[i:])
        return f"_modules/{module.replace('.', '/')}.html#{qualname}"
    raise BookError(f"no module of {obj_path!r} can be imported")


_LINK = re.compile(r'(<a class="source-link" data-object="([^"]+)" href=")([^"]*)(")')


def prepare_chapter(nb: dict) -> dict:
    """An executed chapter as the book shows it: the parameters cells hidden, links from the
    displayed source to the book's source pages, no execution counts' gaps to explain."""
    for cell in nb["cells"]:
        tags = cell.setdefault("metadata", {}).setdefault("tags", [])
        if any(t in tags for t in HIDDEN_TAGS) and "remove-cell" not in tags:
            tags.append("remove-cell")
        for out in cell.get("outputs", []):
            data = out.get("data", {})
            html_text = data.get("text/html")
            if html_text is None:
                continue
            text = "".join(html_text) if isinstance(html_text, list) else html_text
            data["text/html"] = _LINK.sub(
                lambda m: m.group(1) + source_link_target(m.group(2)) + m.group(4), text
            )
    return nb


# --- pages ---------------------------------------------------------------------------------------


def _readme_section(title: str) -> str:
    """The body of the README's section ``## title`` (links to chapters made book-relative)."""
    text = (project_root() / "README.md").read_text()
    m = re.search(rf"^## {re.escape(title)}\s*$(.*?)(?=^## |\Z)", text, re.M | re.S)
    if m is None:
        raise BookError(f"README.md has no section '## {title}' for the book's landing page")
    body = re.sub(r"<!--.*?-->", "", m.group(1), flags=re.S)

    def relink(link: re.Match) -> str:
        label, target = link.group(1), link.group(2)
        chapter = re.fullmatch(r"notebooks/(\d\d_\w+)\.(?:ipynb|py)", target)
        if chapter:
            return f"[{label}]({chapter.group(1)}.ipynb)"
        if re.match(r"[a-z]+://", target):
            return link.group(0)
        return label  # a file of the repository: named, not linked

    return re.sub(r"\[([^\]]+)\]\(([^)]+)\)", relink, body).strip()


def landing_page(chapters: Iterable[Path], profile: str) -> str:
    """The book's first page: what the thesis is about, how to read the companion, the two
    commands and the README's results table."""
    toc = "\n".join(p.stem for p in chapters)
    intro = (HERE / "landing.md").read_text().format(profile=profile)
    return (
        f"{intro}\n\n## Two commands\n\n{_readme_section('Two commands')}\n\n"
        f"## Results\n\n{_readme_section('Results (profile quick)')}\n\n"
        f"```{{toctree}}\n:caption: Chapters\n:maxdepth: 1\n\n{toc}\n```\n\n"
        "```{toctree}\n:caption: Results and reference\n:maxdepth: 1\n\n"
        "results/index\nreferences\napi/index\n```\n"
    )


def results_pages(folder: Path) -> dict[str, str]:
    """One page per results file (``results/*.json``): its settings and every record as a table."""
    pages, names = {}, []
    for path in sorted((project_root() / "results").glob("*.json")):
        data = json.loads(path.read_text())
        records = data.get("records", [])
        if "claims" in data:  # claims.json: one row per claim, its values left to the file
            columns = ("chapter", "name", "verdict", "sentence", "detail")
            records = [{k: c.get(k) for k in columns} for c in data["claims"]]
            data = {k: v for k, v in data.items() if k != "claims"}
        keys = sorted({k for r in records for k in r})
        rows = [[_fmt(r.get(k)) for k in keys] for r in records]
        extra = {k: v for k, v in data.items() if k != "records"}
        body = [
            f"# results/{path.name}",
            "",
            f"{len(records)} records, profile {data.get('profile')}.",
        ]
        for key, value in extra.items():
            if isinstance(value, dict):
                body += ["", f"## {key}", "", markdown_table(
                    [[k, _fmt(v)] for k, v in sorted(_flatten(value).items())], ["field", "value"]
                )]  # fmt: skip
        body += ["", "## Records", "", markdown_table(rows, keys)]
        pages[f"results/{path.stem}.md"] = "\n".join(body) + "\n"
        names.append(path.stem)
    toc = "\n".join(names)
    pages["results/index.md"] = (
        "# Results files\n\nThe final evaluations behind the chapters' tables, as committed in "
        f"`results/`.\n\n```{{toctree}}\n:maxdepth: 1\n\n{toc}\n```\n"
    )
    return pages


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list):
        return ", ".join(_fmt(v) for v in value)
    return "–" if value is None else str(value)


def documented_modules() -> tuple[list[str], list[str], list[str]]:
    """The package's modules for the API reference by layer: (core, wings, application), each
    sorted."""
    names = [m.name for m in pkgutil.walk_packages(thesis_rl.__path__, "thesis_rl.")]

    def within(name: str, packages: tuple[str, ...]) -> bool:
        return any(name == p or name.startswith(p + ".") for p in packages)

    names = [n for n in names if not within(n, NOT_DOCUMENTED)]
    wings = [n for n in names if within(n, WINGS)]
    app = [n for n in names if within(n, APPLICATION)]
    core = [n for n in names if n not in wings and n not in app]
    return sorted(core), sorted(wings), sorted(app)


def api_pages() -> dict[str, str]:
    """The API reference: one page per module, from its docstrings, listed by layer."""
    core, wings, app = documented_modules()
    pages = {}
    for name in core + wings + app:
        pages[f"api/{name}.md"] = f"# `{name}`\n\n```{{eval-rst}}\n.. automodule:: {name}\n```\n"
    pages["api/index.md"] = (
        "# API reference\n\nThe core package, which the chapters teach from, the chapters' "
        "wings built on it, and the application above both. Every page links to its highlighted "
        "source.\n\n"
        "```{toctree}\n:caption: Core\n:maxdepth: 1\n\n" + "\n".join(core) + "\n```\n\n"
        "```{toctree}\n:caption: Chapter wings\n:maxdepth: 1\n\n" + "\n".join(wings) + "\n```\n\n"
        "```{toctree}\n:caption: Application\n:maxdepth: 1\n\n" + "\n".join(app) + "\n```\n"
    )
    return pages


# --- the build -----------------------------------------------------------------------------------


#: The bibliography page: every work the chapters and the API reference cite.
REFERENCES_PAGE = """# References

The thesis, the papers its method builds on and those this companion cites besides.

```{bibliography}
:all:
```
"""


def repository_url() -> str:
    """Where the book's launch buttons open the chapters: ``$THESIS_RL_REPOSITORY_URL``, else the
    checkout's ``origin`` remote when it is a GitHub URL, else "" (no launch buttons)."""
    env = os.environ.get("THESIS_RL_REPOSITORY_URL")
    if env is not None:
        return env.rstrip("/")
    try:
        remote = subprocess.run(
            ["git", "-C", str(project_root()), "remote", "get-url", "origin"],
            capture_output=True, text=True, timeout=10, check=False,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return ""
    m = re.fullmatch(
        r"(?:https://github\.com/|git@github\.com:)([\w.-]+/[\w.-]+?)(?:\.git)?", remote
    )
    return f"https://github.com/{m.group(1)}" if m else ""


def stage(profile: str, source: Path) -> Path:
    """Write the book's Sphinx source for ``profile`` into ``source`` (emptied first)."""
    chapters = executed_chapters(profile)
    if source.exists():
        shutil.rmtree(source)
    (source / "_static").mkdir(parents=True)
    shutil.copy2(HERE / "conf.py", source / "conf.py")
    shutil.copy2(HERE / "book.css", source / "_static" / "book.css")
    shutil.copy2(HERE / "references.bib", source / "references.bib")
    pages = {
        "index.md": landing_page(chapters, profile),
        "references.md": REFERENCES_PAGE,
        **results_pages(source),
        **api_pages(),
    }
    for name, text in pages.items():
        (source / name).parent.mkdir(parents=True, exist_ok=True)
        (source / name).write_text(text)
    for path in chapters:
        nb = prepare_chapter(json.loads(path.read_text()))
        (source / path.name).write_text(json.dumps(nb, indent=1))
    return source


def build_book(profile: str = "quick", out: str | Path | None = None, quiet: bool = True) -> Path:
    """Build the book of ``profile`` from its executed chapters and return its ``index.html``.
    Warnings are errors. ``out``: the site's folder (default ``build/book/<profile>/html``)."""
    base = book_dir(profile)
    source = stage(profile, base / "source")
    html = Path(out).expanduser().resolve() if out else base / "html"
    args = [
        "-b",
        "html",
        "-W",
        "--keep-going",
        "-d",
        str(base / "doctrees"),
        str(source),
        str(html),
    ]
    if quiet:
        args.insert(0, "-q")
    with environment({"THESIS_RL_REPOSITORY_URL": repository_url()}):  # read by the staged conf.py
        status = build_main(args)
    if status != 0:
        raise BookError(f"Sphinx could not build the book from {source} (see its messages above)")
    index = html / "index.html"
    atomic_write_text(html / ".nojekyll", "")  # static hosts serve the _static folder as is
    return index
