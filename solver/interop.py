"""The bridge to python-control: controllers as ``TransferFunction``, FRF data as ``FrequencyResponseData``.

python-control is the library fjrtune's users already script with. Its frequency responses
hold angular frequency (rad/s) and the layout ``[output, input, frequency]``; fjrtune's hold
``freq_hz`` with frequency on the first axis. These functions convert between the two without
loss: a configuration becomes one ``FrequencyResponseData`` (SISO for :class:`FRFData`, n x n
for :class:`FRFMatrixData`), named after the configuration.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from .controller import Controller
from .frf import FRFData
from .frf_matrix import FRFMatrixData


def to_control(controller: Controller):
    """A controller as a python-control ``TransferFunction`` (with ``dt`` for a discrete one).

    Parameters
    ----------
    controller : Controller
        For example ``fjrtune.design(...).controller``.

    Returns
    -------
    control.TransferFunction
    """
    return controller.to_tf()


def from_control(tf) -> Controller:
    """A :class:`Controller` from a SISO python-control ``TransferFunction``.

    Raises
    ------
    ValueError
        For a MIMO system, or a discrete one without a sample time.
    """
    return Controller.from_tf(tf)


def frf_to_control(frf: FRFData | FRFMatrixData) -> dict:
    """FRF data as python-control frequency responses, one per configuration.

    Parameters
    ----------
    frf : FRFData or FRFMatrixData
        One joint's FRFs (each configuration gives a SISO response) or matrix FRFs (each gives
        an n x n response, outputs and inputs in the data's label order).

    Returns
    -------
    dict of str to control.FrequencyResponseData
        Keyed by configuration name, in the data's order; frequencies in rad/s as python-control
        holds them, and each response named after its configuration (``sysname``).
    """
    import control

    out = {}
    for config in frf.configs:
        response = np.asarray(config.response)
        # fjrtune: frequency first; python-control: [output, input, frequency]
        data = response[None, None, :] if response.ndim == 1 else np.moveaxis(response, 0, -1)
        out[config.name] = control.FrequencyResponseData(data, 2 * np.pi * config.freq_hz, name=config.name)
    return out


def _frdata(response) -> np.ndarray:
    # python-control 0.10.1 renamed ``fresp`` (deprecated since) to ``frdata``
    frdata = getattr(response, "frdata", None)
    return response.fresp if frdata is None else frdata


def _responses(responses) -> tuple[list[str], list]:
    if isinstance(responses, Mapping):
        return [str(k) for k in responses], list(responses.values())
    if hasattr(responses, "omega"):  # a single FrequencyResponseData
        responses = [responses]
    seq = list(responses)
    return [getattr(r, "name", None) or f"c{i}" for i, r in enumerate(seq)], seq


def frf_from_control(responses, thetas: Sequence | None = None, labels: Sequence[str] | None = None,
                     metadata: Mapping[str, str] | None = None) -> FRFData | FRFMatrixData:
    """FRF data from python-control frequency responses, one per configuration.

    Parameters
    ----------
    responses : FrequencyResponseData, sequence of them, or mapping of name to them
        All SISO (gives :class:`FRFData`) or all square n x n (gives :class:`FRFMatrixData`).
        Configuration names are the mapping's keys, else each response's name.
    thetas : sequence, optional
        Per configuration: a scheduling value (SISO) or n values (matrix), or None.
    labels : sequence of str, optional
        Matrix data only: the row and column names (default ``"1" ... "n"``).
    metadata : mapping, optional
        The data's metadata (``units``, ``joint``, ...).

    Returns
    -------
    FRFData or FRFMatrixData

    Raises
    ------
    ValueError
        When the responses are neither all SISO nor all square of one size, or when the data
        fail the FRF checks (frequencies positive and increasing, finite responses, ...).
    """
    names, seq = _responses(responses)
    if not seq:
        raise ValueError("no frequency responses given; pass one control.FrequencyResponseData per configuration")
    shapes = sorted({(int(r.noutputs), int(r.ninputs)) for r in seq})
    if len(shapes) != 1 or shapes[0][0] != shapes[0][1]:
        raise ValueError(f"the responses have sizes {shapes} (outputs, inputs): give all SISO or all square of one size")
    n = shapes[0]
    freqs = [np.asarray(r.omega, dtype=float) / (2 * np.pi) for r in seq]
    # python-control: [output, input, frequency] -> fjrtune: frequency first
    data = [np.moveaxis(np.asarray(_frdata(r), dtype=complex), -1, 0) for r in seq]
    if n == (1, 1):
        return FRFData.from_arrays(freqs, [d[:, 0, 0] for d in data], names=names, thetas=thetas, metadata=metadata)
    return FRFMatrixData.from_arrays(freqs, data, names=names, labels=labels, thetas=thetas, metadata=metadata)
