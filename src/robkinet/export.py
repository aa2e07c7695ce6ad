"""Export a trained network to ONNX or TorchScript: ``targets (n, 4, 4) → configs``.

The exported graph holds **the scenario's feature encoding and the network**: its input is
``targets`` (``(n, 4, 4)`` float32 world-frame poses, any ``n``), its output ``configs``
(``(n, out_dim)`` float32, inside the output space's limits by construction; ``(n, heads,
out_dim)`` for a network with several heads, every head's answer, the caller picks by
checking them). What it does not hold: the exact check, retries, refinement and, for
``ammr-dc``, the closed-form IK of the arm (the graph answers the base ψ, x, y).

ONNX goes through torch's TorchScript-based exporter (``dynamo=False``: no ``onnxscript``
needed), opset :data:`OPSET`, with a dynamic batch axis; ONNX Runtime runs it
(``pip install 'robkinet[export]'``). TorchScript is ``torch.jit.trace`` of the same module
(``torch.jit.load`` reads it back without robkinet installed).
"""

from __future__ import annotations

import copy
import warnings
from pathlib import Path

import torch
from torch import nn

from .errors import InvalidInputError, RobkinetError

__all__ = ["TargetsToConfigs", "export_sampler", "export_run", "FORMATS", "OPSET"]

FORMATS = ("onnx", "torchscript")
OPSET = 17
SUFFIX = {"onnx": ".onnx", "torchscript": ".torchscript.pt"}


class TargetsToConfigs(nn.Module):
    """``targets (n, 4, 4)`` → ``configs (n, out_dim)``: the scenario's features, then the network."""

    def __init__(self, sampler):
        super().__init__()
        net = getattr(sampler, "net", None)
        if not isinstance(net, nn.Module) or sampler.scenario is None:
            raise InvalidInputError(f"{getattr(sampler, 'name', sampler)!r}: only a built network "
                                    "sampler (robkinet, ann) can be exported")
        self.net = net
        self.scenario = sampler.scenario

    def forward(self, targets: torch.Tensor) -> torch.Tensor:
        out = self.net(self.scenario.features(targets))
        return out.squeeze(-2) if out.dim() == 3 and out.shape[-2] == 1 else out


def _example(sampler, n: int = 8) -> torch.Tensor:
    return sampler.scenario.sample_targets(n, seed=0, dtype=torch.float32)


def export_sampler(sampler, fmt: str, out: str | Path) -> Path:
    """Write ``sampler``'s network (with the feature encoding) to ``out`` in ``fmt``
    (``"onnx"`` or ``"torchscript"``); returns the path written."""
    if fmt not in FORMATS:
        raise InvalidInputError(f"unknown export format {fmt!r}; valid: {', '.join(FORMATS)}")
    wrapper = TargetsToConfigs(sampler)
    # a copy of the network (moving it to the CPU in float32 leaves the sampler's alone); the
    # scenario is shared: it is read, never changed, and holds what need not copy (a URDF
    # scenario's read-only training defaults, a collision checker's C++ models)
    model = copy.deepcopy(wrapper, memo={id(wrapper.scenario): wrapper.scenario})
    model = model.to("cpu").float().eval()
    example = _example(sampler)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad(), warnings.catch_warnings():
        # torch warns that the TorchScript-based exporter and tracing are legacy, and that the
        # features' constant tensors are baked into the trace (they are constants)
        warnings.simplefilter("ignore")
        if fmt == "torchscript":
            traced = torch.jit.trace(model, (example,), check_trace=False)
            traced.save(str(out))
        else:
            try:
                import onnx  # noqa: F401
            except ImportError:
                raise RobkinetError("ONNX export needs the export extra: "
                                    "pip install 'robkinet[export]'") from None
            torch.onnx.export(model, (example,), str(out), dynamo=False, opset_version=OPSET,
                              input_names=["targets"], output_names=["configs"],
                              dynamic_axes={"targets": {0: "n"}, "configs": {0: "n"}})
    return out


def export_run(run_dir: str | Path, fmt: str, out: str | Path | None = None) -> Path:
    """Export the trained network of ``run_dir`` (see :func:`robkinet.training.load_run`);
    ``out`` defaults to ``run_dir/model.onnx`` or ``run_dir/model.torchscript.pt``."""
    from .training import load_run

    if fmt not in FORMATS:
        raise InvalidInputError(f"unknown export format {fmt!r}; valid: {', '.join(FORMATS)}")
    sampler = load_run(run_dir)
    return export_sampler(sampler, fmt, out if out is not None else Path(run_dir) / f"model{SUFFIX[fmt]}")
