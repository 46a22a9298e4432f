"""Figures a lecturer can project: the compare sheet has a panel per requested method, refusals
included with their reason, the reference with its opacity, and one colour bar for the error maps."""
import pytest
import torch

import toolkit
from toolkit import bench
from toolkit.bench import figures


def _result(h=6, w=8, value=0.5):
    img = torch.full((h, w, 3), value)
    return type("R", (), {"image": img, "alpha": torch.full((h, w), 0.7)})()


def test_compare_panels_keep_every_requested_method_in_order():
    ref = _result()
    rows = [{"method": "raycast", "supported": True, "seconds": 0.1, "ssim": 0.99},
            {"method": "vtk_fixed_point", "supported": False, "reason": "the VTK peer supports 1-D TFs only"},
            {"method": "splat", "supported": True, "seconds": 0.2, "ssim": 0.9},
            {"method": "reference", "supported": True, "seconds": 1.0}]
    images = {"raycast": _result(value=0.55).image, "splat": _result(value=0.4).image}
    panels = bench.compare_panels(rows, images, ref)
    assert [p.method for p in panels] == ["reference", "raycast", "vtk_fixed_point", "splat"]
    assert panels[0].alpha is not None and panels[0].error is None
    assert panels[2].refused and "1-D TFs" in panels[2].reason
    assert float(panels[1].error.max()) == pytest.approx(0.05, abs=1e-6)
    fig = bench.panel_figure(panels, title="tiny")
    titles = [ax.get_title() for ax in fig.axes]
    for p in panels:
        assert any(t.split("\n")[0] == p.method for t in titles), p.method
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert any("1-D TFs" in t.replace("\n", " ") for t in texts)
    bars = [ax for ax in fig.axes if ax.get_ylabel() == "largest channel error"]
    assert len(bars) == 1 and [t.get_text() for t in bars[0].get_yticklabels()][-1] == f"{bench.ERROR_SCALE:.3f}"
    import matplotlib.pyplot as plt
    plt.close(fig)


def test_compare_sheet_shows_a_refusal_in_place(tmp_path):
    if not toolkit.peers.available():
        pytest.skip("pyvista not installed: no VTK refusal to show")
    rows = bench.compare("frog", size=12, width=16, out=tmp_path, repeats=1, methods=["raycast"], progress=False)
    assert [r["method"] for r in rows] == ["raycast", "vtk_fixed_point", "reference"]
    assert rows[1]["supported"] is False and "TransferFunction1D" in rows[1]["reason"]
    assert (tmp_path / "compare.png").stat().st_size > 1000
    assert "not supported" in (tmp_path / "summary.md").read_text()


def test_panel_figure_needs_panels():
    with pytest.raises(ValueError, match="panels"):
        figures.panel_figure([])


def test_log_ticks_do_not_crowd():
    import matplotlib.pyplot as plt

    for lo, hi in ((0.011, 0.019), (0.004, 0.09), (1e-3, 2.0), (1e-4, 30.0)):
        fig, ax = plt.subplots()
        ax.set_xscale("log")
        ax.set_xlim(lo, hi)
        figures._log_ticks(ax.xaxis, lo, hi)
        ticks = [t for t in ax.get_xticks() if lo <= t <= hi]
        assert 3 <= len(ticks) <= 9, (lo, hi, ticks)
        labels = [ax.xaxis.get_major_formatter()(t) for t in ticks]
        assert len(set(labels)) == len(labels), labels  # distinct, plain numbers
        plt.close(fig)


def test_a_method_that_crashes_in_compare_is_a_panel_with_its_reason(tmp_path, broken_method):
    rows = bench.compare("gaussian_blob", size=8, width=10, out=tmp_path, vtk=False, repeats=1,
                         methods=["broken_fake", "raycast"], progress=False)
    assert [r["method"] for r in rows] == ["broken_fake", "raycast", "reference"]
    assert rows[0]["failed"] and "TypeError: boom" in rows[0]["reason"]
    assert "| broken_fake | failed with TypeError: boom |" in (tmp_path / "summary.md").read_text()
