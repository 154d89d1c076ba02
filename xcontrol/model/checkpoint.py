"""Checkpoint files of the latent model and the policy: atomic writes and checked reads.

A checkpoint is one ``torch.save`` file holding a dict of plain types and tensors only, so that
it loads with ``torch.load(weights_only=True)``::

    {"format": "xcontrol-checkpoint", "format_version": 1,
     "kind": "latent" | "policy",
     "arch": {...},          # everything needed to rebuild the model (model.arch())
     "state_dict": {...},    # name -> tensor (CPU)
     "metadata": {...}}      # free: robots and profile hashes, training config, data sources,
                             # code revision, held-out metrics ...

Writes go to a temporary file in the destination directory, are fsync'ed and then moved into
place, so a reader never sees a half-written checkpoint; an existing file is kept unless
``overwrite=True`` (the CLI's ``--force``). Every read failure raises
:class:`~xcontrol.errors.CheckpointError` naming the file and the reason.
"""

from __future__ import annotations

import logging
import os
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from xcontrol.errors import CheckpointError, XControlError
from xcontrol.model.latent import LatentSpaceModel
from xcontrol.model.policy import CVAEPolicy

log = logging.getLogger(__name__)

#: The tag every xcontrol checkpoint carries under ``"format"``.
FORMAT_TAG = "xcontrol-checkpoint"
#: The version this code writes.
FORMAT_VERSION = 1
#: The versions this code reads.
SUPPORTED_VERSIONS: tuple[int, ...] = (1,)
#: Model builders by checkpoint kind.
BUILDERS: dict[str, Callable[[Mapping[str, Any]], nn.Module]] = {
    "latent": LatentSpaceModel.from_arch,
    "policy": CVAEPolicy.from_arch,
}
_TOP_KEYS = ("format", "format_version", "kind", "arch", "state_dict", "metadata")
_PLAIN = (str, int, float, bool, type(None))


def _check_kind(kind: str, path: Path) -> None:
    if kind not in BUILDERS:
        raise CheckpointError(f"checkpoint {path}: unknown kind {kind!r}; valid kinds: "
                              f"{', '.join(BUILDERS)}")


def _check_plain(value: Any, where: str, path: Path) -> None:
    """Raise unless ``value`` is nested dicts (str keys) / lists / tuples of plain scalars."""
    if isinstance(value, _PLAIN):
        return
    if isinstance(value, Mapping):
        for key, item in value.items():
            if not isinstance(key, str):
                raise CheckpointError(f"checkpoint {path}: {where} has a non-string key "
                                      f"{key!r}; keys must be strings")
            _check_plain(item, f"{where}.{key}", path)
        return
    if isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            _check_plain(item, f"{where}[{i}]", path)
        return
    raise CheckpointError(f"checkpoint {path}: {where} is a {type(value).__name__} "
                          f"({value!r}); only str, int, float, bool, None, lists and dicts are "
                          "stored (convert paths with str(), numpy scalars with .item())")


def save_checkpoint(path: str | os.PathLike[str], model_or_state: nn.Module | Mapping[str, Any],
                    *, kind: str, arch: Mapping[str, Any] | None = None,
                    metadata: Mapping[str, Any] | None = None,
                    overwrite: bool = False) -> Path:
    """Write a checkpoint atomically.

    The state is checked against ``arch`` before anything is written (the model is rebuilt from
    ``arch`` and the state loaded into it strictly), so a written checkpoint always loads.

    Args:
        path: Destination file; its parent directories are created.
        model_or_state: The model, or its ``state_dict()``.
        kind: ``"latent"`` or ``"policy"``.
        arch: The model's architecture (``model.arch()``); taken from the model when omitted.
        metadata: Free plain-type dict (robots and their profile hashes, training config, data
            sources, code revision, held-out metrics ...).
        overwrite: Replace an existing file (the CLI's ``--force``).

    Returns:
        The path written.

    Raises:
        CheckpointError: The file exists and ``overwrite`` is false, the arch or metadata holds
            non-plain values, the state does not fit the arch, or the write fails.
    """
    path = Path(path)
    _check_kind(kind, path)
    if path.exists() and not overwrite:
        raise CheckpointError(f"checkpoint {path} already exists; pass --force (overwrite=True) "
                              "to replace it")
    if isinstance(model_or_state, nn.Module):
        if arch is None and hasattr(model_or_state, "arch"):
            arch = model_or_state.arch()
        state = model_or_state.state_dict()
    elif isinstance(model_or_state, Mapping):
        state = model_or_state
    else:
        raise CheckpointError(f"checkpoint {path}: expected a model or a state_dict, got "
                              f"{type(model_or_state).__name__}")
    if arch is None:
        raise CheckpointError(f"checkpoint {path}: arch is required when saving a state_dict")
    arch = dict(arch)
    metadata = dict(metadata or {})
    _check_plain(arch, "arch", path)
    _check_plain(metadata, "metadata", path)
    tensors: dict[str, torch.Tensor] = {}
    for name, value in state.items():
        if not isinstance(value, torch.Tensor):
            raise CheckpointError(f"checkpoint {path}: state_dict entry {name!r} is a "
                                  f"{type(value).__name__}, not a tensor")
        tensors[str(name)] = value.detach().to("cpu").contiguous().clone()
    try:
        BUILDERS[kind](arch).load_state_dict(tensors, strict=True)
    except (XControlError, ValueError, TypeError, KeyError, RuntimeError) as e:
        raise CheckpointError(f"checkpoint {path}: the state does not fit the {kind} arch, "
                              f"not written: {e}") from e
    payload = {"format": FORMAT_TAG, "format_version": FORMAT_VERSION, "kind": kind,
               "arch": arch, "state_dict": tensors, "metadata": metadata}
    _atomic_save(payload, path, overwrite)
    log.info("wrote %s checkpoint %s (%d tensors)", kind, path, len(tensors))
    return path


def _atomic_save(payload: dict[str, Any], path: Path, overwrite: bool) -> None:
    """torch.save to a temp file beside ``path``, fsync, then move it into place."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as e:
        raise CheckpointError(f"checkpoint {path}: cannot write in {path.parent}: {e}") from e
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        # mkstemp creates 0600; give the file the permissions a plain open() would (umask).
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        if overwrite:
            os.replace(tmp, path)
        else:
            # A hard link fails if the destination appeared meanwhile (no silent clobbering);
            # fall back to a rename where the filesystem has no hard links.
            try:
                os.link(tmp, path)
            except FileExistsError:
                raise CheckpointError(f"checkpoint {path} already exists; pass --force "
                                      "(overwrite=True) to replace it") from None
            except OSError:
                if path.exists():
                    raise CheckpointError(f"checkpoint {path} already exists; pass --force "
                                          "(overwrite=True) to replace it") from None
                os.replace(tmp, path)
        _fsync_dir(path.parent)
    except OSError as e:
        raise CheckpointError(f"checkpoint {path}: write failed: {e}") from e
    finally:
        if tmp.exists():
            tmp.unlink()


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def read_checkpoint(path: str | os.PathLike[str], *, kind: str) -> dict[str, Any]:
    """Read and validate a checkpoint file without building the model.

    Args:
        path: Checkpoint file.
        kind: Expected kind, ``"latent"`` or ``"policy"``.

    Returns:
        The checkpoint dict (keys ``format``, ``format_version``, ``kind``, ``arch``,
        ``state_dict``, ``metadata``).

    Raises:
        CheckpointError: Missing, truncated or corrupt, foreign, of another kind, or of an
            unsupported format version.
    """
    path = Path(path)
    _check_kind(kind, path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path}: file not found")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: not a regular file")
    try:
        with path.open("rb") as f:
            head = f.read(4)
    except OSError as e:
        raise CheckpointError(f"checkpoint {path}: cannot be read: {e}") from e
    if not head:
        raise CheckpointError(f"checkpoint {path}: empty file (truncated)")
    is_zip = head == b"PK\x03\x04"
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001
        # torch.load parses arbitrary bytes here: a foreign or damaged file can make the
        # (weights-only) unpickler raise nearly anything (UnpicklingError, KeyError, OSError,
        # struct.error ...). Every such failure is the same user-facing fact.
        if is_zip:
            reason = "truncated or corrupt (the torch archive cannot be read)"
        else:
            reason = "not a torch checkpoint file (foreign or corrupt)"
        detail = (str(e).strip().splitlines() or [""])[0][:120]
        raise CheckpointError(f"checkpoint {path}: {reason} [{type(e).__name__}: {detail}]") \
            from e
    if not isinstance(data, dict) or data.get("format") != FORMAT_TAG:
        raise CheckpointError(f"checkpoint {path}: a torch file but not an xcontrol checkpoint "
                              f"(no 'format': {FORMAT_TAG!r} tag)")
    version = data.get("format_version")
    if version not in SUPPORTED_VERSIONS:
        raise CheckpointError(f"checkpoint {path}: unsupported format version {version!r}; "
                              f"this xcontrol reads versions "
                              f"{', '.join(str(v) for v in SUPPORTED_VERSIONS)}")
    missing = [k for k in _TOP_KEYS if k not in data]
    if missing:
        raise CheckpointError(f"checkpoint {path}: corrupt, missing entries {missing}")
    if data["kind"] != kind:
        raise CheckpointError(f"checkpoint {path}: is a {data['kind']!r} checkpoint, expected "
                              f"a {kind!r} checkpoint")
    for key in ("arch", "state_dict", "metadata"):
        if not isinstance(data[key], dict):
            raise CheckpointError(f"checkpoint {path}: corrupt, {key} is a "
                                  f"{type(data[key]).__name__}, not a dict")
    return data


def checkpoint_robots(data: Mapping[str, Any]) -> tuple[str, ...]:
    """Robot names in a latent checkpoint dict from :func:`read_checkpoint`."""
    robots = data.get("arch", {}).get("robots", [])
    return tuple(r.get("name", "?") for r in robots if isinstance(r, Mapping))


def load_checkpoint(path: str | os.PathLike[str], *, kind: str,
                    require_robots: Sequence[str] = ()) -> tuple[nn.Module, dict[str, Any]]:
    """Load a checkpoint and rebuild its model.

    Args:
        path: Checkpoint file.
        kind: ``"latent"`` (returns a :class:`~xcontrol.model.latent.LatentSpaceModel`) or
            ``"policy"`` (returns a :class:`~xcontrol.model.policy.CVAEPolicy`).
        require_robots: Robots the caller needs (latent checkpoints only).

    Returns:
        ``(model, metadata)``; the model is on the CPU, float32, in eval mode.

    Raises:
        CheckpointError: As :func:`read_checkpoint`, or the arch cannot be built, the weights do
            not fit it, or a required robot is missing (the message lists the robots it has).
    """
    path = Path(path)
    data = read_checkpoint(path, kind=kind)
    if require_robots:
        if kind != "latent":
            raise CheckpointError(f"checkpoint {path}: require_robots applies to latent "
                                  f"checkpoints, not {kind!r}")
        have = checkpoint_robots(data)
        lacking = [r for r in require_robots if r not in have]
        if lacking:
            raise CheckpointError(f"checkpoint {path}: lacks robot(s) {', '.join(lacking)}; it "
                                  f"has: {', '.join(have) or 'none'}")
    try:
        model = BUILDERS[kind](data["arch"])
    except (XControlError, ValueError, TypeError, KeyError) as e:
        raise CheckpointError(f"checkpoint {path}: invalid {kind} arch: {e}") from e
    try:
        model.load_state_dict(data["state_dict"], strict=True)
    except (RuntimeError, TypeError, KeyError) as e:
        first = str(e).strip().splitlines()
        raise CheckpointError(f"checkpoint {path}: weights do not match its arch: "
                              f"{' '.join(line.strip() for line in first[:3])}") from e
    model.eval()
    return model, dict(data["metadata"])
