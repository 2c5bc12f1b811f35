"""Data shipped with the package: the aerodynamic presets (docs/model.md section 6) and the
reference system ``personnel`` (docs/model.md section 7).

Coefficient tables are plain tuples, checked once when a configuration is loaded."""

from __future__ import annotations

from .errors import ConfigError

#: Angle-of-attack grid of both presets, degrees.
PRESET_ALPHA_DEG = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 40.0, 50.0, 60.0, 75.0, 90.0,
                    120.0, 150.0, 180.0)

#: ``name -> {"CT": ..., "CN": ...}``; tangential and normal force coefficients against
#: :data:`PRESET_ALPHA_DEG`. Representative tables: the flat circular canopy is unstable at
#: alpha = 0 and trims near 15 deg, the aeroconical one is stable at alpha = 0.
AERO_PRESETS = {
    "flat_circular": {
        "CT": (0.80, 0.79, 0.77, 0.74, 0.70, 0.65, 0.60, 0.50, 0.40, 0.30, 0.15, 0.00,
               -0.20, -0.35, -0.40),
        "CN": (0.0, -0.030, -0.040, 0.000, 0.060, 0.120, 0.180, 0.280, 0.340, 0.360, 0.340,
               0.300, 0.200, 0.100, 0.0),
    },
    "aeroconical": {
        "CT": (0.90, 0.89, 0.87, 0.84, 0.80, 0.75, 0.70, 0.60, 0.50, 0.38, 0.20, 0.00,
               -0.20, -0.35, -0.40),
        "CN": (0.0, 0.040, 0.080, 0.120, 0.160, 0.200, 0.240, 0.300, 0.340, 0.360, 0.340,
               0.300, 0.200, 0.100, 0.0),
    },
}

#: The 28 ft personnel parachute with a 100 kg store: masses in kg, ``z`` in m from the
#: canopy reference point O towards the store, moments of inertia in kg m^2 about each body's
#: own mass centre.
PERSONNEL_BODIES = (
    {"name": "canopy", "mass": 6.0, "z": 0.5, "Ixx": 17.0, "Izz": 34.0},
    {"name": "lines", "mass": 3.0, "z": 4.3, "Ixx": 13.3, "Izz": 3.0},
    {"name": "store", "mass": 100.0, "z": 8.5, "Ixx": 12.0, "Izz": 4.0},
)
PERSONNEL_D0 = 8.53  # m, nominal diameter of the 28 ft canopy


def personnel_config(canopy: str = "flat_circular", **overrides) -> dict:
    """The configuration dictionary (docs/model.md section 8) of the reference system.

    ``overrides`` are flat names: any of ``mu11 mu33 mu55 mu15 mu66`` (added mass), ``D0 Cmq
    z_cp`` (canopy), ``rho g wind_ned`` (environment), ``formulation`` or ``name``.
    """
    if not isinstance(canopy, str) or canopy not in AERO_PRESETS:
        raise ConfigError(f"canopy: must be one of {', '.join(AERO_PRESETS)}, got {canopy!r}")
    config = {
        "name": f"personnel-{canopy}",
        "bodies": [dict(b) for b in PERSONNEL_BODIES],
        "canopy": {"D0": PERSONNEL_D0, "aero": canopy, "Cmq": 0.0, "z_cp": 0.0},
        "added_mass": {"mu11": 0.2, "mu33": 0.4, "mu55": 0.01, "mu15": 0.0, "mu66": 0.0},
        "formulation": "kirchhoff",
        "environment": {"rho": 1.225, "g": 9.80665, "wind_ned": [0.0, 0.0, 0.0]},
    }
    sections = {"added_mass": ("mu11", "mu33", "mu55", "mu15", "mu66"),
                "canopy": ("D0", "Cmq", "z_cp"),
                "environment": ("rho", "g", "wind_ned")}
    for key, value in overrides.items():
        for section, names in sections.items():
            if key in names:
                config[section][key] = value
                break
        else:
            if key in ("formulation", "name"):
                config[key] = value
            else:
                raise ConfigError(f"{key}: unknown override of personnel (known: "
                                  f"{', '.join(n for ns in sections.values() for n in ns)}, "
                                  "formulation, name)")
    return config
