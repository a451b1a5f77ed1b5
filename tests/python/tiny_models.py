"""Small generators shared by the tests (not a test module: pytest collects only ``test_*.py``)."""
import torch

from training import models


def tiny_semantic(fm, head=None, kind: str = "suhmo-rnn", **cfg):
    """A tiny semantic generator of ``kind`` on face model ``fm`` (extra ``GenConfig`` keys in ``cfg``, e.g.
    ``leak``, ``leak_scale``, the activity keys), in eval mode; with ``head`` (D,) its head output is that
    constant (the last layer's weights zero, its bias ``head``)."""
    c = models.GenConfig.preset(kind, "tiny", state="semantic", modes=fm.modes, **cfg)
    g = models.build_generator(c, spectral_norm=False).eval()
    g.set_face_model(fm)
    if head is not None:
        with torch.no_grad():
            g.out.fc3.weight.zero_()
            g.out.fc3.bias.copy_(torch.as_tensor(head, dtype=torch.float32))
    return g
