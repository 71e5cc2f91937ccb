"""Reading torch-named state dicts from disk: .npz, .safetensors, and .pth/.pt if torch is installed."""
import pathlib
import pickle
from typing import Mapping

import numpy as np

from delightmono_jax.errors import first_line

TORCH_SUFFIXES = (".pth", ".pt")
SUFFIXES = (".npz", ".safetensors") + TORCH_SUFFIXES


def load_state_dict(path) -> dict[str, np.ndarray]:
  """-> ``{torch name: numpy array}``. A torch file is read with ``torch.load(weights_only=True)`` (no pickled
  code runs); its non-tensor entries (e.g. Monodepth2's ``height``/``width``) are dropped. Nothing is downloaded."""
  file = pathlib.Path(path)
  if not file.is_file():
    raise FileNotFoundError(f"weights file {str(file)!r} does not exist")
  suffix = file.suffix.lower()
  if suffix not in SUFFIXES:
    raise ValueError(f"weights file {str(file)!r}: got suffix {suffix!r}, expected one of {', '.join(SUFFIXES)}")
  if suffix in TORCH_SUFFIXES:
    return _load_torch(file)
  try:
    if suffix == ".npz":
      with np.load(file, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}
    from safetensors.numpy import load_file
    return load_file(str(file))
  except Exception as e:  # numpy and safetensors raise many types for a damaged file
    raise ValueError(f"weights file {str(file)!r} is not a readable {suffix} file ({first_line(e)})") from e


def _load_torch(file: pathlib.Path) -> dict[str, np.ndarray]:
  try:
    import torch
  except ImportError:
    raise ValueError(f"weights file {str(file)!r}: reading a torch file needs torch installed; or convert it to "
                     ".safetensors or .npz first") from None
  try:
    data = torch.load(file, map_location="cpu", weights_only=True)
  except pickle.UnpicklingError as e:  # weights_only refuses any pickled object that is not a tensor or a container
    raise ValueError(f"weights file {str(file)!r} is not a plain torch state dict: it is damaged, or holds pickled "
                     "objects other than tensors, which are never loaded") from e
  except (RuntimeError, OSError, EOFError) as e:
    raise ValueError(f"weights file {str(file)!r} is not a readable torch file ({first_line(e)})") from e
  if not isinstance(data, dict):
    raise ValueError(f"weights file {str(file)!r}: got a {type(data).__name__}, expected a state dict")
  bad = [k for k in data if not isinstance(k, str)]
  if bad:
    raise ValueError(f"weights file {str(file)!r}: key {bad[0]!r} is a {type(bad[0]).__name__}, expected the "
                     "parameters' names (str)")
  tensors = {k: v.detach().float().numpy() if v.is_floating_point() else v.numpy()
             for k, v in data.items() if isinstance(v, torch.Tensor)}
  if not tensors:
    raise ValueError(f"weights file {str(file)!r} holds no tensor at its top level (its keys: "
                     f"{', '.join(map(str, list(data)[:8])) or 'none'}); save the state dict itself, for example "
                     "checkpoint['state_dict'] of a training checkpoint")
  return tensors


def find_weights_file(directory, stem: str) -> pathlib.Path:
  """``DIR/stem`` with one of the readable suffixes (Monodepth2 folders: encoder, depth, pose_encoder, pose)."""
  folder = pathlib.Path(directory)
  for suffix in SUFFIXES:
    if (folder / f"{stem}{suffix}").is_file():
      return folder / f"{stem}{suffix}"
  raise FileNotFoundError(f"{str(folder)!r} has no {stem}{{{','.join(SUFFIXES)}}}")


def save_torch_state_dict(path, state_dict: Mapping) -> None:
  """``{name: numpy array or int/float/bool}`` -> a torch file that ``torch.load(weights_only=True)`` reads (arrays as
  tensors, other values as they are, as Monodepth2 saves its metadata); written whole or not at all."""
  try:
    import torch
  except ImportError:
    raise ValueError(f"writing {str(path)!r} (a torch file) needs torch installed (pip install torch)") from None
  file = pathlib.Path(path)
  partial = file.with_name(file.name + ".partial")
  torch.save({k: torch.from_numpy(np.ascontiguousarray(v)) if isinstance(v, np.ndarray) else v
              for k, v in state_dict.items()}, partial)
  partial.replace(file)
