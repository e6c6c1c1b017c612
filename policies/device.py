"""The one check of a --device / device argument, for training and inference alike."""
from __future__ import annotations

import torch

from common.errors import UserError


def torch_device(name: str, what: str = "device") -> torch.device:
    """torch.device('cpu' or 'cuda'); UserError naming `what` for any other name, or for cuda
    on a machine without a CUDA GPU (before any file is read or any work is done)."""
    if name not in ("cpu", "cuda"):
        raise UserError(f"{what} {name!r}: expected cpu or cuda")
    if name == "cuda" and not torch.cuda.is_available():
        raise UserError(f"{what} 'cuda': no CUDA GPU is available here (torch "
                        f"{torch.__version__}); use cpu")
    return torch.device(name)
