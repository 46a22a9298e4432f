"""The benchmark suite on tiny settings: the report is complete, its PNGs are linked relatively, and
every number in it is a field of a row of results.jsonl; ``compare`` writes its three files."""
import json
import math
import re
from pathlib import Path

import pytest
import torch

import toolkit
from toolkit import bench
from toolkit.bench.fmt import sig

# a number as the report writes it (row ids like "r12" and names like "float64" are not numbers)
NUMBER = re.compile(r"(?<![\w.])\d+(?:\.\d+)?(?:e[-+]?\d+)?(?![\w])")

TINY = dict(size=12, width=20, reference_step=0.5, repeats=1, slow_repeats=1, thumbnail=24,
            sweeps={"raycast": {"step": (1.0,), "classification": ("pre",), "early_termination": (0.95,),
                                "skipping": ("octree",)},
                    "splat": {"kernel": ("tent",), "classification": ("post",)},
                    bench.VTK_METHOD: {"sample_distance": (1.0,)}},
            combos={"raycast": ({"step": 1.0, "early_termination": 0.99},)},
            scaling_sizes=(8, 12), scaling_widths=(12, 20), scaling_repeats=1)
SCENES = ["gaussian_blob", "frog"]


def _methods():
    names = [m for m in ("raycast", "splat") if m in toolkit.methods()]
    return names + ([bench.VTK_METHOD] if toolkit.peers.available() else [])


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    torch.set_num_threads(2)
    out = tmp_path_factory.mktemp("bench")
    rows = bench.run_bench(quick=True, out=out, scenes=SCENES, methods=_methods(), progress=False, **TINY)
    return out, rows


def _allowed_numbers(rows) -> set[str]:
    """Every way the report may write a value found in the rows."""
    ok = {str(t) for t in bench.SSIM_TARGETS}

    def walk(v):
        if isinstance(v, bool) or v is None:
            return
        if isinstance(v, (int, float)):
            if not math.isfinite(v):
                return
            for x in (v, abs(v)):
                ok.update({f"{x:.3g}", f"{x:.0f}", f"{x:.4f}", f"{x:.2f}", f"{x:.1f}", str(x)})
        elif isinstance(v, str):
            ok.update(NUMBER.findall(v))
        elif isinstance(v, dict):
            for k, x in v.items():
                walk(k)
                walk(x)
        elif isinstance(v, (list, tuple)):
            for x in v:
                walk(x)

    walk(rows)
    return ok


def _sections(report: str) -> dict[str, str]:
    parts = re.split(r"^## ", report, flags=re.M)
    return {p.split("\n", 1)[0].strip(): p for p in parts[1:]}


def test_files_and_rows(tiny_run):
    out, rows = tiny_run
    for name in ("results.jsonl", "summary.csv", "report.md"):
        assert (out / name).stat().st_size > 100, name
    lines = (out / "results.jsonl").read_text().splitlines()
    assert len(lines) == len(rows)
    loaded = [json.loads(line) for line in lines]
    assert [r["id"] for r in loaded] == [r["id"] for r in rows]
    sweep = [r for r in loaded if r["kind"] == "sweep" and r["supported"]]
    assert sweep
    for r in sweep:
        for key in ("scene", "method", "options", "seconds", "samples", "ssim", "psnr", "threads",
                    "precompute_seconds", "min", "max", "runs", "cpu", "torch"):
            assert key in r, key
        assert r["min"] <= r["seconds"] <= r["max"]
        assert 0 < r["ssim"] <= 1
    methods = {r["method"] for r in sweep}
    assert "raycast" in methods
    if toolkit.peers.available():
        assert bench.VTK_METHOD in methods
    assert {"reference", "sweep", "effect", "scaling", "fit"} <= {r["kind"] for r in loaded}
    # a knob value a method cannot use is a row too, with the reason
    assert all(r.get("reason") for r in loaded if r.get("supported") is False)
    csv_lines = (out / "summary.csv").read_text().splitlines()
    assert csv_lines[0].startswith("id,kind,scene,method")
    assert len(csv_lines) == 1 + sum(r["kind"] != "total" for r in loaded)


def test_report_is_complete_and_links_relative_pngs(tiny_run):
    out, rows = tiny_run
    report = (out / "report.md").read_text()
    sections = _sections(report)
    assert list(sections)[0] == "Headline"
    scored = [s for s in SCENES if any(r.get("scene") == s and r["kind"] == "reference" and r["supported"]
                                       for r in rows)]
    assert "gaussian_blob" in scored
    for s in scored:
        assert s in sections, s
        body = sections[s]
        for heading in ("### Time against quality", "### Every method with its default options",
                        "### Sweeps, one knob at a time", "### What each effect costs",
                        "### Scaling with volume and image size"):
            assert heading in body, (s, heading)
        for png in (f"{s}_pareto.png", f"{s}_grid.png", f"{s}_scaling.png", f"{s}_raycast_sweep.png"):
            assert f"]({png})" in body, (s, png)
        assert f"| {s} |" in sections["Headline"]
    for s in SCENES:
        if s not in scored:  # real data absent here: one line says why
            assert f"Not benchmarked: **{s}**" in report
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert links
    for link in links:
        assert not link.startswith("/") and "://" not in link and ".." not in link, link
        assert (out / link).is_file() and (out / link).stat().st_size > 200, link
    # the headline names, per scene and target, a method, its configuration and its time
    head = sections["Headline"]
    for t in bench.SSIM_TARGETS:
        assert f"SSIM ≥ {t}" in head


def test_every_number_in_the_report_comes_from_a_row(tiny_run):
    out, _ = tiny_run
    rows = bench.load_rows(out / "results.jsonl")
    allowed = _allowed_numbers(rows)
    report = (out / "report.md").read_text()
    table_numbers = [n for line in report.splitlines() if line.startswith("|") for n in NUMBER.findall(line)]
    assert len(table_numbers) > 50
    strays = sorted({n for n in NUMBER.findall(report) if n not in allowed})
    assert not strays, f"numbers in report.md that no row holds: {strays[:20]}"


def test_early_termination_defaults_beside_vtks_and_what_each_threshold_saves(tiny_run):
    out, rows = tiny_run
    report = (out / "report.md").read_text()
    sections = _sections(report)
    head = sections["Early ray termination"]
    assert "| raycast | off |" in head
    if toolkit.peers.available():
        vtk = next(r for r in rows if r["method"] == bench.VTK_METHOD and r["kind"] == "sweep")
        assert vtk["resolved_options"]["early_termination"] == pytest.approx(1 - 255 / 32767)
        assert f"| {bench.VTK_METHOD} | 0.9922 |" in head
    for s in ("gaussian_blob",):
        assert "### Early ray termination: what each threshold saves and costs" in sections[s]
        study = [r for r in rows if r.get("scene") == s and r["method"] == "raycast" and r["kind"] == "sweep"
                 and r.get("knob") in ("default", "early_termination")]
        off, on = sorted(study, key=lambda r: r["knob"])   # "default" (off), then 0.95
        assert on["resolved_options"]["early_termination"] == 0.95 and off["termination_time"] == 1
        assert on["termination_baseline"] == off["id"] == off["termination_baseline"]
        assert on["paired_baseline"] == off["id"] and on["termination_time"] == on["paired_ratio"]
        assert on["termination_samples"] == pytest.approx(on["samples"] / off["samples"]) and on["samples"] <= off["samples"]
        assert on["termination_ssim_change"] == pytest.approx(on["ssim"] - off["ssim"])
        assert f"| raycast | 0.95 | {sig(on['seconds'])} |" in sections[s]


def test_skipping_study_puts_time_beside_samples_against_brute_force(tiny_run):
    out, rows = tiny_run
    sections = _sections((out / "report.md").read_text())
    assert "| raycast | octree |" in sections["Empty-space skipping"]
    for s in SCENES:
        assert "### Empty-space skipping: what it saves and costs" in sections[s]
        study = [r for r in rows if r.get("scene") == s and r["method"] == "raycast" and r["kind"] == "sweep"
                 and r.get("knob") in ("default", "skipping")]
        off = next(r for r in study if r["knob"] == "default")
        on = next(r for r in study if r["knob"] == "skipping")
        assert on["resolved_options"]["skipping"] == "octree" and off["skipping_time"] == 1
        assert on["skipping_baseline"] == off["id"] == off["skipping_baseline"]
        # timed interleaved with the run without skipping: the median of the rounds' ratios
        assert on["paired_baseline"] == off["id"] and on["skipping_time"] == on["paired_ratio"]
        assert on["runs"] == TINY["repeats"]
        assert on["skipping_samples"] == pytest.approx(on["samples"] / off["samples"]) and on["samples"] <= off["samples"]
        assert on["skipping_ssim_change"] == pytest.approx(on["ssim"] - off["ssim"], abs=1e-12)
        assert f"| raycast | octree | {sig(on['seconds'])} | {sig(on['skipping_time'])}× |" in sections[s]


def test_paired_runs_interleave_the_baseline_and_take_the_rounds_ratios():
    """Rounds alternate which configuration goes first; a machine that slows down over the run
    (each frame slower than the last) leaves the median ratio near the true one (here 2)."""
    from types import SimpleNamespace
    from toolkit.bench.timing import paired_runs

    calls, clock = [], [1.0]

    def frame(name, cost):
        def fn():
            clock[0] *= 1.1                    # drift: every frame 10% slower than the one before
            calls.append(name)
            return SimpleNamespace(stats=SimpleNamespace(seconds=cost * clock[0], precompute_seconds=0.0))
        return fn

    _, t = paired_runs(frame("on", 2.0), frame("off", 1.0), 4, 10.0, 1)
    assert calls == ["on", "off", "off", "on", "on", "off", "off", "on", "on", "off"]
    assert t["runs"] == 4 and t["paired_ratio_min"] < 2 < t["paired_ratio_max"]
    assert t["paired_ratio"] == pytest.approx(2.0, rel=0.01)
    assert t["paired_seconds"] > 0 and "warmup_only" not in t
    # the slow rule (slow_seconds, slow_repeats) looks at both warm-ups: a slow baseline takes
    # slow_repeats rounds, none at all leaves the warm-ups as the one round
    calls.clear()
    _, t = paired_runs(frame("on", 0.1), frame("off", 50.0), 4, 10.0, 1)
    assert t["runs"] == 1 and len(calls) == 4
    calls.clear()
    _, t = paired_runs(frame("on", 0.1), frame("off", 50.0), 4, 10.0, 0)
    assert calls == ["on", "off"] and t["warmup_only"] and t["runs"] == 1


def test_skipping_summary_calls_slower_only_when_every_paired_round_was():
    from toolkit.bench import skipping
    off = {"id": "r1", "scene": "a", "method": "raycast", "kind": "sweep", "knob": "default", "supported": True,
           "seconds": 1.0, "min": 0.9, "max": 1.2, "samples": 100, "resolved_options": {"skipping": None}}
    rows = [off]
    for i, (lo, med) in enumerate(((1.05, 1.2), (0.95, 1.1))):
        rows.append({"id": f"r{i + 2}", "scene": "a", "method": "raycast", "kind": "sweep", "knob": "skipping",
                     "supported": True, "seconds": 5.0, "min": 5.0, "max": 5.0, "samples": 50,
                     "paired_baseline": "r1", "paired_ratio": med, "paired_ratio_min": lo, "paired_ratio_max": 1.3,
                     "resolved_options": {"skipping": ("octree", "distance")[i]}})
    skipping.derive(rows, ["a"])
    ids = {r["id"]: r for r in rows}
    # the rounds' ratios decide, not the medians of runs made minutes apart (5 s against 1 s here)
    assert [r["skipping_time"] for r in rows[1:]] == [1.2, 1.1]
    assert [skipping.clearly_slower(r, ids) for r in rows[1:]] == [True, False]


def test_skipping_summary_calls_slower_only_beyond_the_runs_spread():
    from toolkit.bench import skipping
    off = {"id": "r1", "scene": "a", "method": "raycast", "kind": "sweep", "knob": "default", "supported": True,
           "seconds": 1.0, "min": 0.9, "max": 1.2, "samples": 100, "resolved_options": {"skipping": None}}
    rows = [off]
    for i, (lo, med, fell) in enumerate(((1.3, 1.4, False), (1.0, 1.1, True), (0.4, 0.5, False))):
        rows.append({"id": f"r{i + 2}", "scene": "a", "method": "raycast", "kind": "sweep", "knob": "skipping",
                     "supported": True, "seconds": med, "min": lo, "max": med + 0.1, "samples": 50,
                     "resolved_options": {"skipping": ("octree", "distance", "auto")[i]},
                     "counters": {"skipping_fallback": 1} if fell else {}})
    skipping.derive(rows, ["a"])
    ids = {r["id"]: r for r in rows}
    assert [skipping.clearly_slower(r, ids) for r in rows[1:]] == [True, False, False]
    text = "\n".join(skipping.summary_section(rows, ["a"], ["raycast"]))
    assert "| raycast | octree | 1.4–1.4× | 0.5–0.5× | a (1.4×) | none | none |" in text
    assert "| raycast | distance | 1.1–1.1× | 0.5–0.5× | none | a (1.1×) | a |" in text
    assert "| raycast | auto | 0.5–0.5× | 0.5–0.5× | none | none | none |" in text


def test_report_is_a_function_of_the_rows(tiny_run):
    out, _ = tiny_run
    before = (out / "report.md").read_text()
    rows = bench.load_rows(out / "results.jsonl")
    assert bench.derive(rows) == rows  # derived fields are already there, and derive is idempotent
    bench.write_report(rows, out)
    assert (out / "report.md").read_text() == before


def test_effects_and_fits_are_rows(tiny_run):
    _, rows = tiny_run
    by_id = {r["id"]: r for r in rows}
    effects = [r for r in rows if r["kind"] == "effect" and r["supported"]]
    assert {"shading", "gradient_opacity"} <= {r["effect"] for r in effects}
    for r in effects:
        pair = by_id[r["pair"]]
        assert pair["kind"] == "sweep" and pair["knob"] == "default" and pair["method"] == r["method"]
        w, wo = (r, pair) if r["variant"] == "with" else (pair, r)
        assert r["cost"] == pytest.approx(w["seconds"] / wo["seconds"])
    shaded = [r for r in effects if r["effect"] == "shading" and r["variant"] == "with" and r["method"] == "raycast"]
    assert shaded and "shading" in shaded[0]["stages"]
    fits = [r for r in rows if r["kind"] == "fit"]
    assert {f["axis"] for f in fits} == {"volume", "image"}
    for f in fits:
        assert all(by_id[i]["method"] == f["method"] for i in f["rows"])
        assert math.isfinite(f["exponent"])


def test_derive_marks_the_pareto_front_and_fits_power_laws():
    base = {"scene": "s", "supported": True, "shape": [8, 8, 8], "width": 16, "height": 16}
    rows = [{**base, "id": "r1", "kind": "sweep", "method": "a", "knob": "default", "seconds": 1.0, "ssim": 0.9},
            {**base, "id": "r2", "kind": "sweep", "method": "a", "knob": "step", "seconds": 2.0, "ssim": 0.95},
            {**base, "id": "r3", "kind": "sweep", "method": "b", "knob": "default", "seconds": 3.0, "ssim": 0.93},
            {**base, "id": "r4", "kind": "sweep", "method": "b", "knob": "x", "seconds": 0.5, "ssim": 0.8}]
    rows += [{**base, "id": f"r{5 + i}", "kind": "scaling", "method": "a", "axis": "volume", "knob": "default",
              "shape": [n, n, n], "seconds": 1.0 * (n / 8) ** 3} for i, n in enumerate((16, 32))]
    out = bench.derive(rows)
    front = {r["id"] for r in out if r.get("pareto")}
    assert front == {"r4", "r1", "r2"}
    fit = [r for r in out if r["kind"] == "fit"]
    assert len(fit) == 1 and fit[0]["exponent"] == pytest.approx(3.0) and fit[0]["rows"] == ["r1", "r5", "r6"]
    assert out[1]["vs_default"] == pytest.approx(2.0)
    assert bench.derive(out) == out


def test_a_scene_that_cannot_load_is_skipped_with_one_line(tmp_path, monkeypatch, capsys):
    def broken(size):
        raise ValueError("the broken_test scene needs data that is not here")

    monkeypatch.setitem(toolkit.scenes._CATALOGUE, "broken_test", broken)
    rows = bench.run_bench(quick=True, out=tmp_path, scenes=["broken_test"], methods=["raycast"], progress=False,
                           **TINY)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if "broken_test" in line]
    assert len(lines) == 1 and "skipping broken_test" in lines[0]
    assert rows[0]["kind"] == "skipped" and "not here" in rows[0]["reason"]
    assert "Not benchmarked: **broken_test**" in (tmp_path / "report.md").read_text()


def test_user_volume_gets_a_default_transfer_function(tmp_path):
    pytest.importorskip("toolkit.io")
    g = torch.linspace(-1, 1, 10)
    z, y, x = torch.meshgrid(g, g, g, indexing="ij")
    vol = toolkit.Volume(100 * torch.exp(-(x * x + y * y + z * z) * 3), spacing=(1.0, 1.0, 2.0))
    path = toolkit.io.save(vol, tmp_path / "my-blob.nrrd")
    rows = bench.run_bench(quick=True, out=tmp_path / "out", volume=str(path), scenes=[], methods=["raycast"],
                           progress=False, effects=False, scaling_sizes=(), scaling_widths=(),
                           **{k: v for k, v in TINY.items() if not k.startswith("scaling_")})
    runs = [r for r in rows if r["kind"] == "sweep" and r["supported"]]
    assert runs and {r["scene"] for r in runs} == {"my_blob"}
    assert all(r["ssim"] > 0.5 for r in runs)
    assert "## my_blob" in (tmp_path / "out" / "report.md").read_text()


def test_default_scenes_include_a_hard_case_and_real_data():
    names = bench.default_scenes()
    for s in ("marschner_lobb", "gaussian_blob", "nested_shells", "sphere", "frog", "mni_brain"):
        assert s in names
    hard = [n for n in toolkit.scenes.names() if n.startswith("hard_")]
    chosen = [n for n in names if n.startswith("hard_") or n == "small_blobs"]
    assert len(chosen) == 1 and (chosen[0] in hard if hard else chosen[0] == "small_blobs")


def test_presets():
    q, f = bench.BenchConfig.quick(), bench.BenchConfig.full()
    assert 24 <= q.size <= 32 and 48 <= q.width <= 64
    assert max(f.scaling_sizes) >= 128 and max(f.scaling_widths) >= 256
    assert q.repeats >= 2 and f.repeats >= 3


def test_bad_arguments_raise_value_error(tmp_path):
    with pytest.raises(ValueError, match="unknown scene"):
        bench.run_bench(quick=True, out=tmp_path, scenes=["nope"])
    with pytest.raises(ValueError, match="unknown method"):
        bench.run_bench(quick=True, out=tmp_path, scenes=["gaussian_blob"], methods=["magic"])


def test_compare_writes_png_summary_and_json(tmp_path):
    rows = bench.compare("gaussian_blob", size=12, width=24, out=str(tmp_path), vtk=False, repeats=1,
                         methods=["raycast"])
    for name in ("compare.png", "summary.md", "results.json"):
        assert (tmp_path / name).stat().st_size > 100, name
    data = json.loads((tmp_path / "results.json").read_text().replace("Infinity", "1e999"))
    assert data["scene"] == "gaussian_blob" and [r["method"] for r in data["rows"]] == ["raycast", "reference"]
    assert Path(tmp_path / "summary.md").read_text().count("| raycast |") == 1
    assert 0 < rows[0]["ssim"] <= 1


def test_a_method_that_crashes_is_recorded_not_fatal(tmp_path, broken_method):
    rows = bench.run_bench(quick=True, out=tmp_path, scenes=["gaussian_blob"], methods=["broken_fake"],
                           progress=False, effects=False, **TINY)
    failed = [r for r in rows if r.get("failed")]
    assert failed and all("TypeError: boom" in r["reason"] for r in failed)
    assert (tmp_path / "report.md").is_file()
