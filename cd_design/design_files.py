"""
Design files: ``design.npz`` (every matrix) and ``design.yaml`` (the summary a person reads).

``design.npz`` is authoritative and is read with ``np.load(allow_pickle=False)``: plain arrays
plus ``meta_json`` (a string array holding the scalars as JSON) and ``format_version``. Arrays:

=================  ===============  ===================================================
key                shape            content
=================  ===============  ===================================================
``u``, ``v``       (m, r), (n, r)   the decouplers U and V, r = min(m, n)
``sigma``          (r,)             singular values of P_CD
``controlled``     (r,) bool        sigma > epsilon
``mode_rows``      (r, (q + 1)^2)   :meth:`SisoBank.to_rows` of the mode controllers
``omega_rad_s``    (N,)             frequency grid, rad/s
``mu``, ``mu_rs``  (N,)             robust-performance and robust-stability mu
``d_scales``       (N, 3)           optimal D-scales of the robust-performance mu
``extra_<name>``   any              ``Design.extras`` (optional): the full-order methods'
                                    figures; a stacked design's scalings and delays
=================  ===============  ===================================================

design.yaml lists a stacked design's delays (``delays``: ``beam_delay_samples`` and
``measurement_delay_samples``, whole samples in stacking order) when it has any.

``meta_json`` also holds ``info`` (``Design.info``, absent or empty for IMC designs), ``flags``
(``Design.flags``: what the design did not do as asked; absent when none); a
``lambda_s`` or ``lambda_rs_limit_s`` without a value (the full-order methods) is ``null``.
Version-1 files of the IMC methods are unchanged (same arrays, same hash).

:func:`load_design` checks presence, shapes, finiteness, the format version and the design hash,
and raises :class:`DesignFileError` naming what is wrong.
"""

from importlib import metadata
import io
import json
import os
from pathlib import Path
import platform
import tempfile
from typing import Any, Dict, Optional, Tuple, Union
import zipfile

from cd_core.lti_bank import SisoBank
from cd_core.weights import Weights
from cd_design.design import Design, design_hash, DESIGN_METHODS
from cd_design.sampled_report import SampledReport
import numpy as np
import yaml

__all__ = ['DESIGN_FORMAT_VERSION', 'DesignFileError', 'PACKAGE_VERSION', 'load_design',
           'save_design']

#: Version of the file layout above; bump on any incompatible change.
DESIGN_FORMAT_VERSION = 1
#: Version of the cd_control package written into design.yaml.
PACKAGE_VERSION = '0.1.0'
NPZ_NAME, YAML_NAME = 'design.npz', 'design.yaml'
_ARRAYS = ('u', 'v', 'sigma', 'controlled', 'mode_rows', 'omega_rad_s', 'mu', 'mu_rs',
           'd_scales')
_EXTRA = 'extra_'
#: A stacked design's whole-sample delays per beam and measurement (cd_design.stacked).
_DELAYS = ('beam_delay_samples', 'measurement_delay_samples')
_META = ('method', 'lambda_s', 'epsilon', 'sample_time_s', 'theta_s', 'tau_s', 'weights',
         'mu_peak', 'mu_peak_omega_rad_s', 'mu_rs_peak', 'lambda_rs_limit_s', 'model_name',
         'model_fingerprint', 'design_hash')


class DesignFileError(ValueError):
    """A design file that is missing, unreadable or inconsistent; the message says which."""


def _versions() -> Dict[str, str]:
    out = {'python': platform.python_version()}
    for dist in ('numpy', 'scipy', 'control', 'slycot'):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = 'not installed'
    return out


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix='.tmp')
    try:
        with os.fdopen(fd, 'wb') as handle:
            handle.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_design(design: Design, out_dir: Union[str, Path]) -> Tuple[Path, Path]:
    """
    Write ``design.npz`` and ``design.yaml`` into ``out_dir`` (created if needed).

    Each file is written to a temporary name and renamed, so a reader never sees half a file.

    Returns
    -------
    tuple of pathlib.Path
        The npz and yaml paths.

    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = design.summary().to_dict()
    meta = {key: summary.get(key) for key in _META}
    if design.info:
        meta['info'] = design.info
    if design.flags:
        meta['flags'] = list(design.flags)
    if design.sampled is not None:
        meta['sampled'] = design.sampled.to_dict()
    arrays: Dict[str, Any] = {_EXTRA + key: np.asarray(value, dtype=float)
                              for key, value in design.extras.items()}
    arrays.update(format_version=np.array(DESIGN_FORMAT_VERSION),
                  meta_json=np.array(json.dumps(meta, sort_keys=True, allow_nan=False)),
                  u=design.u, v=design.v, sigma=design.sigma, controlled=design.controlled,
                  mode_rows=design.modes.to_rows(), omega_rad_s=design.omega_rad_s,
                  mu=design.mu, mu_rs=design.mu_rs, d_scales=design.d_scales)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    npz_path, yaml_path = out / NPZ_NAME, out / YAML_NAME
    _atomic_write(npz_path, buffer.getvalue())
    doc = {'format_version': DESIGN_FORMAT_VERSION, 'package': 'cd_control',
           'package_version': PACKAGE_VERSION, 'matrices': NPZ_NAME, **summary,
           'versions': _versions()}
    delays = {key: [int(k) for k in design.extras[key]] for key in _DELAYS
              if key in design.extras}
    if delays:  # what the controller must apply, beside the p_0 (theta_s, tau_s) it is for
        doc['delays'] = delays
    header = ('# cd_control SVD/IMC robust design (VanAntwerp, Featherstone and Braatz 2001).\n'
              '# Times in seconds (lambda_min is lambda in minutes); the matrices U, V, the\n'
              f'# mode controllers and the mu curves are in {NPZ_NAME}.\n')
    _atomic_write(yaml_path, (header + yaml.safe_dump(doc, sort_keys=False)).encode())
    return npz_path, yaml_path


def _resolve(path: Path) -> Path:
    if path.is_dir():
        return path / NPZ_NAME
    if path.suffix in ('.yaml', '.yml'):
        return path.with_name(NPZ_NAME)
    return path


def _read_npz(npz_path: Path) -> Dict[str, np.ndarray]:
    if not npz_path.is_file():
        raise DesignFileError(f'design file {npz_path} does not exist')
    try:
        with np.load(npz_path, allow_pickle=False) as data:
            missing = sorted(set(_ARRAYS + ('format_version', 'meta_json')) - set(data.files))
            if missing:
                raise DesignFileError(f'design file {npz_path} lacks {", ".join(missing)}')
            return {key: data[key] for key in data.files}
    except DesignFileError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as err:
        raise DesignFileError(f'design file {npz_path} is truncated or corrupt: {err}') from err


def _check_arrays(arrays: Dict[str, np.ndarray], name: Path, method: str) -> None:
    for key in _ARRAYS + tuple(k for k in arrays if k.startswith(_EXTRA)):
        if key == 'controlled':
            if arrays[key].dtype != np.bool_:
                raise DesignFileError(f'{name}: controlled must be boolean, '
                                      f'got {arrays[key].dtype}')
            continue
        if not np.issubdtype(arrays[key].dtype, np.floating):
            raise DesignFileError(f'{name}: {key} must be floating point, '
                                  f'got {arrays[key].dtype}')
        if not np.all(np.isfinite(arrays[key])):
            raise DesignFileError(f'{name}: {key} has NaN or infinite values')
    u, v = arrays['u'], arrays['v']
    if u.ndim != 2 or v.ndim != 2:
        raise DesignFileError(f'{name}: u and v must be 2-D, got shapes {u.shape}, {v.shape}')
    m, n, r = u.shape[0], v.shape[0], min(u.shape[0], v.shape[0])
    width = arrays['mode_rows'].shape[-1] if arrays['mode_rows'].ndim == 2 else 0
    q = {'imc_pi': 1, 'imc_pid': 2}.get(method, int(round(np.sqrt(width))) - 1)
    n_freq = arrays['omega_rad_s'].shape[0] if arrays['omega_rad_s'].ndim == 1 else -1
    expected = {'u': (m, r), 'v': (n, r), 'sigma': (r,), 'controlled': (r,),
                'mode_rows': (r, (q + 1) ** 2), 'omega_rad_s': (n_freq,), 'mu': (n_freq,),
                'mu_rs': (n_freq,), 'd_scales': (n_freq, 3)}
    for key, shape in expected.items():
        if arrays[key].shape != shape or n_freq < 1:
            raise DesignFileError(f'{name}: {key} has shape {arrays[key].shape}, expected '
                                  f'{shape} for {m} lanes, {n} actuators ({method})')


def load_design(path: Union[str, Path]) -> Design:
    """
    Load a design written by :func:`save_design`.

    Parameters
    ----------
    path : str or pathlib.Path
        The design folder, its ``design.npz``, or its ``design.yaml``.

    Raises
    ------
    DesignFileError
        When the file is missing, truncated or corrupt, of an unknown format version, lacks an
        array, has an array of the wrong shape or with NaN, or does not match its design hash
        (or its design.yaml).

    """
    try:
        return _load_design(path)
    except DesignFileError:
        raise
    except (AttributeError, EOFError, KeyError, NotImplementedError, OSError, TypeError,
            ValueError, zipfile.BadZipFile) as err:  # any other damage, said as such
        raise DesignFileError(f'{path}: not a readable design file '
                              f'({type(err).__name__}: {err})') from err


def _load_design(path: Union[str, Path]) -> Design:
    npz_path = _resolve(Path(path))
    arrays = _read_npz(npz_path)
    try:
        version = int(arrays['format_version'])
    except (TypeError, ValueError) as err:
        raise DesignFileError(f'{npz_path}: format_version is not an integer') from err
    if version != DESIGN_FORMAT_VERSION:
        raise DesignFileError(f'{npz_path}: format version {version} is unknown '
                              f'(this build reads version {DESIGN_FORMAT_VERSION})')
    try:
        meta: Dict[str, Any] = json.loads(str(arrays['meta_json']))
    except (TypeError, ValueError) as err:
        raise DesignFileError(f'{npz_path}: meta_json is not valid JSON: {err}') from err
    missing = sorted(set(_META) - set(meta))
    if missing:
        raise DesignFileError(f'{npz_path}: meta_json lacks {", ".join(missing)}')
    if meta['method'] not in DESIGN_METHODS:
        raise DesignFileError(f"{npz_path}: method '{meta['method']}' is unknown")
    if not isinstance(meta.get('info', {}), dict):
        raise DesignFileError(f'{npz_path}: meta_json info is not an object')
    flags = meta.get('flags', [])
    if not (isinstance(flags, list) and all(isinstance(f, str) for f in flags)):
        raise DesignFileError(f'{npz_path}: meta_json flags is not a list of strings')
    _check_arrays(arrays, npz_path, meta['method'])
    for key in arrays:
        arrays[key].setflags(write=False)  # a design is a value, as when computed
    extras = {key[len(_EXTRA):]: value for key, value in arrays.items()
              if key.startswith(_EXTRA)}
    try:
        weights = Weights.from_dict(meta['weights'])
        modes = SisoBank.from_rows(arrays['mode_rows'], float(meta['sample_time_s']))
    except (TypeError, ValueError) as err:
        raise DesignFileError(f'{npz_path}: bad weights or mode controllers: {err}') from err
    design = Design(method=meta['method'], u=arrays['u'], v=arrays['v'],
                    sigma=arrays['sigma'], controlled=arrays['controlled'], modes=modes,
                    lambda_s=_number(meta['lambda_s']), epsilon=float(meta['epsilon']),
                    sample_time_s=float(meta['sample_time_s']), weights=weights,
                    omega_rad_s=arrays['omega_rad_s'], mu=arrays['mu'], mu_rs=arrays['mu_rs'],
                    d_scales=arrays['d_scales'], mu_peak=float(meta['mu_peak']),
                    mu_peak_omega_rad_s=float(meta['mu_peak_omega_rad_s']),
                    mu_rs_peak=float(meta['mu_rs_peak']),
                    lambda_rs_limit_s=_number(meta['lambda_rs_limit_s']),
                    theta_s=float(meta['theta_s']), tau_s=float(meta['tau_s']),
                    model_name=str(meta['model_name']),
                    model_fingerprint=str(meta['model_fingerprint']),
                    design_hash=str(meta['design_hash']), extras=extras,
                    info=dict(meta.get('info', {})), sampled=_sampled(meta, npz_path),
                    flags=tuple(flags))
    if design_hash(design) != design.design_hash:
        raise DesignFileError(f'{npz_path}: content does not match its design_hash '
                              '(edited or corrupted)')
    _check_yaml(npz_path.with_name(YAML_NAME), design.design_hash)
    return design


def _sampled(meta: Dict[str, Any], npz_path: Path) -> Optional[SampledReport]:
    """Return the sampled report of meta_json (None in files written before it existed)."""
    if 'sampled' not in meta:
        return None
    try:
        return SampledReport.from_dict(meta['sampled'])
    except TypeError as err:
        raise DesignFileError(f'{npz_path}: meta_json sampled is not a sampled report: '
                              f'{err}') from err


def _number(value: Any) -> float:
    """Return a meta number as a float, NaN for null (no single lambda)."""
    return float('nan') if value is None else float(value)


def _check_yaml(yaml_path: Path, expected_hash: str) -> None:
    """Check that a design.yaml beside the npz (if any) describes the same design."""
    if not yaml_path.is_file():
        return
    try:
        doc = yaml.safe_load(yaml_path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise DesignFileError(f'{yaml_path} is unreadable: {err}') from err
    if not isinstance(doc, dict) or doc.get('design_hash') != expected_hash:
        raise DesignFileError(f'{yaml_path} does not describe the design in '
                              f'{yaml_path.with_name(NPZ_NAME)} (design_hash differs)')
    if doc.get('format_version') != DESIGN_FORMAT_VERSION:
        raise DesignFileError(f"{yaml_path}: format version {doc.get('format_version')} is "
                              f'unknown (this build reads version {DESIGN_FORMAT_VERSION})')
