from types import SimpleNamespace

import numpy as np
import pytest
import torch

from robkinet.experiments.battery import Pack, Workcell
from robkinet.experiments.battery.animation import episode_gif, task2_frames


def _tiny_episode():
    """One pack, two bolts, two base stops with one executed bolt each (poses made up)."""
    pack = Pack()
    bolts = pack.bolts("random:2", torch.Generator().manual_seed(0))
    p = bolts[:, :3, 3].tolist()
    rec = {"stops": [{"true": [0.0, 0.0, -1.3], "bolts": [p[0]], "arm": [[0.0, -1.0, 1.0, 0, 0, 0]]},
                     {"true": [3.0, 0.2, 1.2], "bolts": [p[1]], "arm": [[1.0, -2.0, 1.5, 0, 1, 0]]}],
           "outcomes": [(0, 0, "ok"), (0, 1, "collision")]}
    return SimpleNamespace(cell=Workcell((pack,)), bolts=[bolts]), rec


def test_frames_visit_every_executed_bolt_at_its_true_base():
    ep, rec = _tiny_episode()
    frames = task2_frames(rec, ep.bolts[0].numpy(), between=1, drive=1)
    # bolt 1; raise (1), drive (1 + arrival), lower (1); bolt 2
    assert len(frames) == 6
    for f, stop in ((frames[0], 0), (frames[-1], 1)):
        s = rec["stops"][stop]
        assert np.array_equal(f.q, np.array(s["true"] + s["arm"][0]))
    assert [f.shown for f in frames] == [(0,)] * 5 + [(0, 1)]
    assert all(np.allclose(f.q[:3], rec["stops"][1]["true"]) for f in frames[3:])


def test_the_gif_writer_makes_a_multi_frame_looping_gif(tmp_path):
    pytest.importorskip("matplotlib")
    PIL = pytest.importorskip("PIL.Image")
    ep, rec = _tiny_episode()
    path = episode_gif(ep, rec, tmp_path / "t.gif", between=1, drive=1, size=(2.0, 1.5), dpi=50,
                       fps=5)
    with PIL.open(path) as im:
        assert im.format == "GIF" and im.n_frames == 6 and im.size == (100, 75)
        assert im.info["loop"] == 0
        pictures = []
        for k in range(im.n_frames):
            im.seek(k)
            pictures.append(np.asarray(im.convert("RGB")))
        assert im.info["duration"] == 8 * 200  # the last frame held
    assert not np.array_equal(pictures[0], pictures[-1])  # the robot moved
