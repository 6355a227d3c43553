"""US Standard Atmosphere 1976 (geometric altitude in ft, imperial outputs), day-of-flight density.

Layers 0-71 km geopotential (enough for any drop test; tables are required to 50 kft). All functions
are pure JAX, differentiable in altitude and vmappable.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

FT_PER_M = 1.0 / 0.3048
R_EARTH_M = 6356766.0
G0_MPS2 = 9.80665
R_AIR_J_PER_KG_K = 287.05287
GAMMA_AIR = 1.4
KG_PER_M3_TO_SLUG_PER_FT3 = 0.0019403203
PA_TO_LBF_PER_FT2 = 0.020885434
MPS_TO_FPS = FT_PER_M

# Geopotential base heights (m), base temperatures (K), lapse rates (K/m), base pressures (Pa).
_HB_M = np.array([0.0, 11000.0, 20000.0, 32000.0, 47000.0, 51000.0, 71000.0])
_TB_K = np.array([288.15, 216.65, 216.65, 228.65, 270.65, 270.65, 214.65])
_LB_K_PER_M = np.array([-0.0065, 0.0, 0.001, 0.0028, 0.0, -0.0028, -0.002])
_PB_PA = np.array([101325.0, 22632.06, 5474.889, 868.0187, 110.9063, 66.93887, 3.956420])

#: Highest geometric altitude the table covers, ft (71 km geopotential ~ 236 kft; stop at 200 kft).
MAX_ALTITUDE_FT = 200000.0
MIN_ALTITUDE_FT = -5000.0


def _layer_state(alt_ft):
    """Temperature (K) and pressure (Pa) at geometric altitude ``alt_ft``."""
    z_m = jnp.asarray(alt_ft) / FT_PER_M
    h_m = R_EARTH_M * z_m / (R_EARTH_M + z_m)  # geopotential height
    idx = jnp.clip(jnp.searchsorted(jnp.asarray(_HB_M), h_m, side="right") - 1, 0, len(_HB_M) - 1)
    hb = jnp.asarray(_HB_M)[idx]
    tb = jnp.asarray(_TB_K)[idx]
    lb = jnp.asarray(_LB_K_PER_M)[idx]
    pb = jnp.asarray(_PB_PA)[idx]
    dh = h_m - hb
    t_k = tb + lb * dh
    lb_safe = jnp.where(lb == 0.0, 1.0, lb)
    p_grad = pb * (tb / t_k) ** (G0_MPS2 / (R_AIR_J_PER_KG_K * lb_safe))
    p_iso = pb * jnp.exp(-G0_MPS2 * dh / (R_AIR_J_PER_KG_K * tb))
    p_pa = jnp.where(lb == 0.0, p_iso, p_grad)
    return t_k, p_pa


def temperature_r(alt_ft):
    """Static temperature, degrees Rankine.

    Arguments:
        alt_ft: geometric altitude, ft, scalar or array (outside the layer table the end
            layers' laws are extrapolated).

    Returns:
        T, deg R, of the shape of ``alt_ft``.
    """
    return _layer_state(alt_ft)[0] * 1.8


def pressure_lbf_per_ft2(alt_ft):
    """Static pressure, lbf/ft^2.

    Arguments:
        alt_ft: geometric altitude, ft, scalar or array (outside the layer table the end
            layers' laws are extrapolated).

    Returns:
        p, lbf/ft^2, of the shape of ``alt_ft``.
    """
    return _layer_state(alt_ft)[1] * PA_TO_LBF_PER_FT2


def density_slug_per_ft3(alt_ft):
    """US 1976 density, slug/ft^3.

    Arguments:
        alt_ft: geometric altitude, ft, scalar or array (outside the layer table the end
            layers' laws are extrapolated).

    Returns:
        rho = p / (R T), slug/ft^3, of the shape of ``alt_ft``.
    """
    t_k, p_pa = _layer_state(alt_ft)
    return p_pa / (R_AIR_J_PER_KG_K * t_k) * KG_PER_M3_TO_SLUG_PER_FT3


def speed_of_sound_fps(alt_ft):
    """Speed of sound, ft/s.

    Arguments:
        alt_ft: geometric altitude, ft, scalar or array (outside the layer table the end
            layers' laws are extrapolated).

    Returns:
        a = sqrt(gamma R T), ft/s, of the shape of ``alt_ft``.
    """
    t_k, _ = _layer_state(alt_ft)
    return jnp.sqrt(GAMMA_AIR * R_AIR_J_PER_KG_K * t_k) * MPS_TO_FPS


class AbstractDensityModel(eqx.Module):
    """Air density vs geometric altitude."""

    def __call__(self, alt_ft):
        raise NotImplementedError


class StandardDensity(AbstractDensityModel):
    """US Standard Atmosphere 1976."""

    def __call__(self, alt_ft):
        return density_slug_per_ft3(alt_ft)


class TableDensity(AbstractDensityModel):
    """Day-of-flight balloon profile: linear in altitude, clamped at the ends (MODEL.md Sec. 3)."""

    altitude_ft: jnp.ndarray
    density_slug_per_ft3: jnp.ndarray

    def __call__(self, alt_ft):
        return jnp.interp(alt_ft, self.altitude_ft, self.density_slug_per_ft3)
