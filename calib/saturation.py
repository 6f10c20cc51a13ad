"""The clipping level of a line image, from the sensor that took it.

SYNOPSIS::

    from calib.saturation import clip_level_dn, manifest_clip_level
    clip_level_dn(rig.sensor)                  # 3956.2 DN for the default sensor
    level, why = manifest_clip_level("out/render")   # from its manifest.json; None without one

A pixel clips in one of two ways (the sensor model, ``sim/noise.py`` steps 3-6):

- its charge reaches the full well; its code is then ``dark + g·FW + g·N(0, σ_read²)``,
  rounded (the read noise is added after the well saturates);
- its code reaches the ADC top, ``2**bit_depth − 1``, exactly.

The level is the lower of the ADC top and ``dark + g·(FW − 3 σ_read)``: three read-noise
standard deviations below the mean full-well code, so each sample of a full pixel is at or
above it with probability 0.9987 (one-sided normal tail), while an unsaturated pixel reaches
it only with a charge within 3 σ_read of the full well (60 e⁻, 0.2 % of the default
30 ke⁻). The default sensor (``scenes/default.toml``: g = 0.13 DN/e⁻, FW = 30 000 e⁻,
σ_read = 20 e⁻, dark = 64 DN, 12 bits) clips at 3956.2 DN, below its ADC top of 4095.

A ``manifest.json`` (written by ``linescan render``) records the rig it rendered, sensor
included (``rig.sensor``). Without that block, or with a value of the wrong type, the
level is unknown: that is an error naming the file and the key, never a silent fallback
to the file's sample type (65535 for a 12-bit image in a 16-bit PNG).
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

from .errors import InputError, RigError
from .rig_toml import number

#: Sensor keys the clipping level depends on (``calib.rig.Sensor``).
SENSOR_KEYS = ("bit_depth", "gain_dn_per_e", "full_well_e", "read_noise_e", "dark_offset_dn")
#: Read-noise standard deviations below the mean full-well code (module docstring).
READ_NOISE_SIGMAS = 3.0


def clip_level_dn(sensor) -> float:
    """Lowest code (DN) of a clipped pixel of ``sensor`` (a ``calib.rig.Sensor``)."""
    full = sensor.dark_offset_dn + sensor.gain_dn_per_e * (
        sensor.full_well_e - READ_NOISE_SIGMAS * sensor.read_noise_e)
    return float(min(2 ** sensor.bit_depth - 1, full))


def manifest_clip_level(directory) -> tuple[float, str] | None:
    """``(level DN, how it was derived)`` from ``directory/manifest.json``; None without one.

    Raises
    ------
    InputError
        The manifest is not JSON, or its ``rig.sensor`` block is missing or holds a key
        of the wrong type; the message names the file and the key.
    """
    path = Path(directory) / "manifest.json"
    if not path.is_file():
        return None
    fix = "it sets the saturation level: repair it, remove it, or give --saturation-level"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:     # never switch the saturation check off silently
        raise InputError(f"{path}: corrupt manifest ({exc}); {fix}") from None
    rig = doc.get("rig") if isinstance(doc, dict) else None
    sensor = rig.get("sensor") if isinstance(rig, dict) else None
    if not isinstance(sensor, dict):
        raise InputError(f"{path}: no rig.sensor table (the rendered sensor); {fix}")
    values = {}
    for key in SENSOR_KEYS:
        if key not in sensor:
            raise InputError(f"{path}: missing key rig.sensor.{key}; {fix}")
        lo = {"bit_depth": 1, "gain_dn_per_e": 0}.get(key, 0)
        try:
            values[key] = number(sensor, key, "rig.sensor", integer=key == "bit_depth", lo=lo,
                                 lo_open=key == "gain_dn_per_e",
                                 hi=16 if key == "bit_depth" else None)
        except RigError as exc:
            raise InputError(f"{path}: {str(exc).removeprefix('rig: ')}; {fix}") from None
    s = SimpleNamespace(**values)            # the attributes of calib.rig.Sensor it needs
    level = clip_level_dn(s)
    adc = 2 ** s.bit_depth - 1
    why = (f"the {s.bit_depth}-bit ADC top" if level >= adc else
           f"full well {s.full_well_e:g} e- x {s.gain_dn_per_e:g} DN/e- + {s.dark_offset_dn:g} DN "
           f"dark - {READ_NOISE_SIGMAS:g} sigma read noise, below the {s.bit_depth}-bit ADC top "
           f"{adc}")
    return level, f"{why}; {path.name}"
