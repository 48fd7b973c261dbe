"""reports/summary.md: assembled from the run's tables (fixtures written here), never computed."""

import subprocess

from ultrasodm.reporting.summary import (
    build_summary,
    demote_headings,
    paste_into_readme,
    readme_block,
    runtime_totals,
    source_commit,
    targets_markdown,
    write_summary,
)

TABLE2 = "**Table 2: accuracy**\n\n| Method | DE |\n|---|---|\n| UltrasODM | **15.8** (1.2) |\n\nnote\n"
ABLATION = "# Ablation effects\n\n| step | effect on DE |\n|---|---|\n| + optical flow | -2.4 (0.9) |\n"
TARGETS = (
    "variant,target,estimator,value,direction,threshold,status,shortfall,note\n"
    'ultrasodm,auroc_worst,acquisition,0.80712,>=,0.8,met,0.0,"long, note"\n'
    "ultrasodm,prompt_accuracy,acquisition,0.765,>=,0.8,missed,0.035,x\n"
    "ultrasodm,reacquisition_cut,acquisition,,>=,0.25,missed (not measurable),,\n"
)
RUNTIME = (
    "# Wall time of the benchmarked jobs\n\n| rule | jobs |\n|---|---|\n| train_model | 33 |\n\n"
    "- jobs: 103\n- sum of job wall times: 2556 s (42.6 min)\n"
    "- machine-speed reference (this run, one thread, EPYC): Python loop 0.091 s\n"
)
SPEED = {
    "machine": {"cpu": "AMD EPYC"},
    "python_loop_s": 0.0912,
    "numpy_matmul_s": 0.0171,
    "torch_conv_s": 0.0514,
    "import_torch_s": 1.871,
}


def test_page_names_the_commit_and_the_machine_speed_then_the_tables_in_order():
    text = build_summary(
        "abc1234-dirty", {"runtime": "- jobs: 3", "table2": TABLE2, "ablation": ABLATION}, machine_speed=SPEED
    )
    assert text.startswith("**Results of this run**")
    assert "\n# " not in text and "\n## " not in text  # pastes under the README's "## Results"
    assert "- commit: `abc1234-dirty`" in text
    assert "Python loop 0.091 s, numpy matmul 0.017 s, torch conv fwd+bwd 0.051 s, `import torch` 1.87 s" in text
    assert "AMD EPYC" in text
    order = [text.index(h) for h in ("### Accuracy: Table 2", "### Ablation effects", "### Runtime")]
    assert order == sorted(order)
    assert "Accuracy: Table 1" not in text  # a table the run did not write is left out
    assert "| UltrasODM | **15.8** (1.2) |" in text  # copied, not recomputed
    assert "\n#### Ablation effects\n" in text  # the included table's own heading sits under the section


def test_without_a_machine_speed_record_the_page_says_so():
    assert "machine-speed reference of this run: not measured in this run" in build_summary("unknown", {})


def test_targets_table_keeps_status_and_shortfall_and_leaves_the_note_in_the_csv(tmp_path):
    import csv
    import io

    md = targets_markdown(list(csv.DictReader(io.StringIO(TARGETS))))
    lines = md.splitlines()
    assert lines[0] == "| variant | target | estimator | value | direction | threshold | status | shortfall |"
    assert "| ultrasodm | auroc_worst | acquisition | 0.807 | >= | 0.8 | met | 0 |" in lines
    assert (
        "| ultrasodm | reacquisition_cut | acquisition | \u2013 | >= | 0.25 | missed (not measurable) | \u2013 |"
        in lines
    )
    assert "long, note" not in md
    assert targets_markdown([]) == "(no uncertainty targets in this run)"


def test_runtime_totals_are_the_bullets_without_the_speed_line():
    assert runtime_totals(RUNTIME) == "- jobs: 103\n- sum of job wall times: 2556 s (42.6 min)"


def test_headings_in_code_fences_are_left_alone():
    assert demote_headings("# a\n```\n# not a heading\n```\n## b") == "#### a\n```\n# not a heading\n```\n##### b"


def test_write_summary_reads_the_files_and_writes_the_page_atomically(tmp_path):
    import json

    paths = {}
    for name, text in [("table2", TABLE2), ("ablation", ABLATION), ("targets", TARGETS), ("runtime", RUNTIME)]:
        paths[name] = tmp_path / f"{name}.txt"
        paths[name].write_text(text)
    speed = tmp_path / "machine_speed.json"
    speed.write_text(json.dumps(SPEED))
    out = tmp_path / "reports" / "summary.md"
    text = write_summary(out, "abc1234", machine_speed=speed, **paths)
    assert out.read_text() == text
    assert "### Uncertainty targets" in text and "| prompt_accuracy |" in text
    assert "- jobs: 103" in text
    assert [p.name for p in out.parent.iterdir()] == ["summary.md"]  # no temporary file left behind


def test_source_commit_outside_a_checkout_is_unknown(tmp_path):
    assert source_commit(tmp_path) == "unknown"


def test_source_commit_names_head_and_marks_a_changed_tree_dirty(tmp_path):
    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "a.txt").write_text("1")
    git("add", "a.txt")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "c")
    head = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=tmp_path, capture_output=True, text=True
    ).stdout.strip()
    assert source_commit(tmp_path) == head
    (tmp_path / "a.txt").write_text("2")
    assert source_commit(tmp_path) == f"{head}-dirty"


def test_readme_block_keeps_the_header_and_the_readme_sections_only():
    page = build_summary("abc1234", {"table2": TABLE2, "ablation": ABLATION, "runtime": "- jobs: 3"}, SPEED)
    block = readme_block(page)
    assert block.startswith("**Results of this run**") and "- commit: `abc1234`" in block
    assert "### Ablation effects" in block and "#### Ablation effects" in block and "- jobs: 3" in block
    assert "Table 2" not in block and "15.8" not in block


def test_paste_into_readme_replaces_only_the_marked_block(tmp_path):
    summary = tmp_path / "summary.md"
    summary.write_text(build_summary("abc1234", {"ablation": ABLATION}, SPEED))
    readme = tmp_path / "README.md"
    readme.write_text("# Title\n\n<!-- results:begin -->\nold figures\n<!-- results:end -->\n\nafter\n")
    paste_into_readme(summary, readme)
    text = readme.read_text()
    assert text.startswith("# Title\n\n<!-- results:begin -->\n**Results of this run**")
    assert "old figures" not in text and "| + optical flow | -2.4 (0.9) |" in text
    assert text.endswith("<!-- results:end -->\n\nafter\n")
    readme.write_text("no markers\n")
    try:
        paste_into_readme(summary, readme)
    except ValueError as exc:
        assert "README.md" in str(exc)
    else:
        raise AssertionError("a README without markers must be refused")
    assert readme.read_text() == "no markers\n"  # left as it was
