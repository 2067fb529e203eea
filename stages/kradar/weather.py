"""Weather of the simulator: what each named weather does to the radar and the camera, and a
continuous severity for fog and snow that acts on both sensors by their physics (decision 0210).

Severity units: fog is a meteorological visibility in metres (lower = denser), snow a snowfall
rate in mm/h liquid-water equivalent (higher = denser). A named weather (the paper's categories)
keeps its table row below; a sequence with a severity gets the physical model instead, which
passes through the named rows at their severities (`NAMED_SEVERITY`; a test holds it there).

Fog (radar-physics.md): camera contrast by Koschmieder, t = exp(-beta d), beta = 2.996 / V;
radar by ITU-R P.840, gamma = K_l(77 GHz) * M, with the liquid water density M from V by a power
law through P.840's two reference fogs (0.05 g/m^3 ~ 300 m, 0.5 g/m^3 ~ 50 m): at 77 GHz even
a 20 m fog costs the radar ~1 dB over 100 m and back. Snow: flake count (camera streaks, radar
near-range backscatter) and the wet-snow radome loss grow with the rate; each term is a power
law through the light-snow and heavy-snow rows (exponents in `SNOW_EXPONENTS`).
"""
from __future__ import annotations

import math

# weather -> (radome loss dB, one-way path loss dB/km, noise-floor factor, near clutter / frame)
WEATHER_RADAR = {"normal": (0.0, 0.0, 1.0, 0), "overcast": (0.0, 0.0, 1.0, 0),
                 "fog": (0.5, 1.6, 1.1, 0), "rain": (3.0, 5.9, 1.6, 150),
                 "sleet": (5.0, 4.0, 2.0, 200), "lightsnow": (3.0, 1.0, 1.5, 150),
                 "heavysnow": (8.0, 2.0, 2.5, 400)}
# weather -> (Koschmieder beta 1/m, airlight grey level, streaks per megapixel, contrast)
WEATHER_CAMERA = {"normal": (0.0005, 0.85, 0, 1.0), "overcast": (0.002, 0.75, 0, 0.9),
                  "fog": (0.06, 0.80, 0, 1.0), "rain": (0.008, 0.6, 900, 0.8),
                  "sleet": (0.012, 0.7, 1500, 0.75), "lightsnow": (0.01, 0.85, 1200, 0.8),
                  "heavysnow": (0.02, 0.85, 4000, 0.6)}

KOSCHMIEDER = 2.996      # visibility = 2.996 / beta (5 % contrast threshold; radar-physics.md)
# ITU-R P.840 specific attenuation coefficient of fog at 77 GHz, (dB/km)/(g/m^3), from its
# double-Debye permittivity of water at 10 C (3.54 at 0 C, 2.71 at 20 C).
K_L_77GHZ = 3.147
# ITU-R P.840: "about 0.05 g/m^3 in medium fog (visibility of the order of 300 m) and 0.5 g/m^3
# in thick fog (visibility of the order of 50 m)": M = 0.5 (V / 50 m)^FOG_LWC_EXPONENT.
FOG_LWC_EXPONENT = math.log(0.5 / 0.05) / math.log(50 / 300)  # -1.285

# Severity families: the weather whose sequences a severity may be given to, with its unit.
FAMILY = {"fog": "fog", "lightsnow": "snow", "heavysnow": "snow"}
UNITS = {"fog": "visibility (m)", "snow": "snowfall rate (mm/h water equivalent)"}
# Named weathers on the severity axes (plots mark them; the fog and snow rows are the anchors).
NAMED_SEVERITY = {"normal": ("fog", KOSCHMIEDER / 0.0005), "overcast": ("fog", KOSCHMIEDER / 0.002),
                  "fog": ("fog", KOSCHMIEDER / 0.06), "lightsnow": ("snow", 1.2),
                  "heavysnow": ("snow", 4.0)}
_S_LIGHT, _S_HEAVY = NAMED_SEVERITY["lightsnow"][1], NAMED_SEVERITY["heavysnow"][1]
_V_FOG = NAMED_SEVERITY["fog"][1]


def _exponent(light: float, heavy: float) -> float:
    return math.log(heavy / light) / math.log(_S_HEAVY / _S_LIGHT)


# Power-law exponents in the snowfall rate, through the light- and heavy-snow rows.
SNOW_EXPONENTS = {
    "beta": _exponent(0.01, 0.02),              # 0.58: extinction by falling snow
    "streaks": _exponent(1200, 4000),           # 1.00: flakes in view ~ number flux ~ rate
    "contrast_loss": _exponent(0.2, 0.4),       # 0.58: 1 - contrast
    "radome_db": _exponent(3.0, 8.0),           # 0.81: wet snow on the radome
    "path_db_km": _exponent(1.0, 2.0),          # 0.58
    "floor_excess": _exponent(0.5, 1.5),        # 0.91: noise-floor factor - 1
    "near_clutter": _exponent(150, 400),        # 0.81: near-range snow/spray returns
}
RADOME_MAX_DB = 15.0  # the top of the 2-15 dB range quoted for wet snow (radar-physics.md)


def family(weather: str) -> str:
    """The severity family of a weather ('fog' or 'snow'); ValueError for one without."""
    try:
        return FAMILY[weather]
    except KeyError:
        raise ValueError(f"weather {weather!r} has no severity (only "
                         f"{', '.join(FAMILY)}: {', '.join(f'{k} in {v}' for k, v in UNITS.items())})"
                         ) from None


def fog_liquid_water(visibility_m: float) -> float:
    """Liquid water density (g/m^3) of a fog of this visibility (ITU-R P.840's two fogs)."""
    return 0.5 * (visibility_m / 50.0) ** FOG_LWC_EXPONENT


def _snow(rate: float, light: float, key: str) -> float:
    return light * (rate / _S_LIGHT) ** SNOW_EXPONENTS[key]


def radar(weather: str, severity: float | None = None) -> tuple[float, float, float, int]:
    """(radome loss dB, one-way path loss dB/km, noise-floor factor, near clutter per frame)."""
    if severity is None:
        return WEATHER_RADAR[weather]
    if severity <= 0:
        raise ValueError(f"{weather} severity must be > 0, got {severity}")
    if family(weather) == "fog":
        m = fog_liquid_water(severity)
        m_named = fog_liquid_water(_V_FOG)
        # condensate on the radome and the raised floor scale with M from the named fog's row
        return (0.5 * m / m_named, K_L_77GHZ * m, 1.0 + 0.1 * m / m_named, 0)
    return (min(RADOME_MAX_DB, _snow(severity, 3.0, "radome_db")),
            _snow(severity, 1.0, "path_db_km"), 1.0 + _snow(severity, 0.5, "floor_excess"),
            int(round(_snow(severity, 150, "near_clutter"))))


def camera(weather: str, severity: float | None = None) -> tuple[float, float, int, float]:
    """(Koschmieder beta 1/m, airlight grey level, streaks per megapixel, contrast)."""
    if severity is None:
        return WEATHER_CAMERA[weather]
    if severity <= 0:
        raise ValueError(f"{weather} severity must be > 0, got {severity}")
    if family(weather) == "fog":
        return (KOSCHMIEDER / severity, WEATHER_CAMERA["fog"][1], 0, 1.0)
    return (_snow(severity, 0.01, "beta"), WEATHER_CAMERA["lightsnow"][1],
            int(round(_snow(severity, 1200, "streaks"))),
            max(0.05, 1.0 - _snow(severity, 0.2, "contrast_loss")))


def contrast_transmission(weather: str, severity: float | None, distance_m: float) -> float:
    """Koschmieder transmission t = exp(-beta d) times the contrast factor: how much of an
    object's contrast against the airlight the camera keeps at `distance_m`."""
    beta, _, _, contrast = camera(weather, severity)
    return contrast * math.exp(-beta * distance_m)
