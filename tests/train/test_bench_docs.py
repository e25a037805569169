"""docs/benchmarks.md is what the benchmarks' JSON files in docs/bench/ say."""

from __future__ import annotations

import json
from pathlib import Path

from train.bench import docs

ROOT = Path(__file__).resolve().parents[2]


def test_the_page_is_written_from_the_json_files() -> None:
    files = {name: ROOT / "docs" / "bench" / f"{name}.json" for name in docs.SOURCES}
    sources = {name: json.loads(path.read_text()) if path.is_file() else None
               for name, path in files.items()}
    assert (ROOT / "docs" / "benchmarks.md").read_text() == docs.render(sources), \
        "docs/benchmarks.md is stale: run python -m train.bench.docs"


def test_a_benchmark_without_its_file_names_the_command_that_writes_it(tmp_path, capsys) -> None:
    out = tmp_path / "benchmarks.md"
    assert docs.main(["--folder", str(tmp_path), "--out", str(out)]) == 0
    text = out.read_text()
    for title, command in docs.SOURCES.values():
        assert f"## {title}" in text and f"Not measured yet: `{command}`." in text
    (tmp_path / "env.json").write_text("{not json")
    assert docs.main(["--folder", str(tmp_path), "--out", str(out)]) == 2
    assert "env.json" in capsys.readouterr().err
