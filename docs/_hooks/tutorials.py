"""MkDocs hook of the rimless site: the tutorials run while the site is built.

Every ``docs/tutorials/*.md`` is a Jupytext Markdown notebook. ``on_files`` executes each one in
a fresh Python kernel (the interpreter that runs mkdocs, so the installed ``rimless``), in a
temporary working directory, and replaces the page by the executed notebook rendered as
Markdown: the code, its printed output and its figures (written beside the page), plus the
executed ``.ipynb`` to download.  A cell that raises fails the build and names the tutorial and
the cell.  ``RIMLESS_DOCS_JOBS`` sets how many tutorials run at once (default: the core count,
at most 4).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jupytext
import nbformat
from jupyter_client.manager import KernelManager
from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File, Files
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError
from nbconvert import MarkdownExporter

HERE = Path(__file__).resolve().parent
TUTORIALS = "tutorials/"
CELL_TIMEOUT_S = 300


def on_config(config):
    # docs/_hooks holds cli_command.py, the typer app as a click command for mkdocs-click
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    return config


def _execute(path: Path) -> tuple[str, dict, nbformat.NotebookNode, float]:
    nb = jupytext.read(path)
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3",
                                 "language": "python"}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=f"rimless-{path.stem}-") as cwd:
        # the kernel talks over local sockets in the working directory, not TCP
        km = KernelManager(kernel_name="python3", transport="ipc",
                           ip=str(Path(cwd) / "kernel"))
        client = NotebookClient(nb, km=km, timeout=CELL_TIMEOUT_S,
                                resources={"metadata": {"path": cwd}})
        try:
            client.execute()
        except CellExecutionError as e:
            first = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
            raise PluginError(f"tutorial {path.name} failed: {first}") from None
    seconds = time.perf_counter() - t0
    body, resources = MarkdownExporter().from_notebook_node(
        nb, resources={"unique_key": path.stem, "output_files_dir": f"{path.stem}_files"})
    return body, resources, nb, seconds


def on_files(files: Files, config) -> Files:
    docs = Path(config["docs_dir"])
    pages = [f for f in files
             if f.src_uri.startswith(TUTORIALS) and f.src_uri.endswith(".md")]
    jobs = int(os.environ.get("RIMLESS_DOCS_JOBS", min(4, os.cpu_count() or 1)))
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        results = list(pool.map(lambda f: _execute(docs / f.src_uri), pages))
    for page, (body, resources, nb, seconds) in zip(pages, results, strict=True):
        print(f"INFO    -  tutorial {page.src_uri} executed in {seconds:.1f} s", flush=True)
        stem = page.src_uri[: -len(".md")]
        download = f"[Download this tutorial as a notebook]({Path(stem).name}.ipynb) (executed)."
        files.remove(page)
        files.append(File.generated(config, page.src_uri, content=body + "\n\n" + download + "\n"))
        files.append(File.generated(config, stem + ".ipynb", content=nbformat.writes(nb)))
        for name, data in resources.get("outputs", {}).items():
            files.append(File.generated(config, TUTORIALS + name, content=data))
    return files
