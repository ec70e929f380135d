"""Material library for the DMDSM sensor simulator (no rclpy).

Every material carries the acoustic properties that shape the pulse-echo ultrasound (US)
response (density, longitudinal sound speed, attenuation) and the optical properties that set
the optoacoustic (OA) source (optical absorption coefficient at the laser wavelength and a
relative OA source strength).  Values are textbook / datasheet figures (Kinsler & Frey,
Onda Corp. acoustic tables, Selfridge 1985) rounded to two significant digits; where a
household item is a blend (coke, lotion, eraser vinyl) the value is an engineering estimate
and marked as such in ``docs/simulator.md``.

Units: density kg/m^3, sound speed m/s, acoustic impedance Rayl (kg m^-2 s^-1),
attenuation dB/(cm MHz) (linear in frequency for condensed matter; air uses its own f^2 law in
``signals``), optical absorption 1/m, OA strength dimensionless in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ['Material', 'MATERIALS', 'get_material', 'material_names']


@dataclass(frozen=True)
class Material:
    """Physical constants of one material.

    Attributes:
        name: library key (lower case).
        density: kg/m^3.
        sound_speed: longitudinal sound speed, m/s.
        attenuation: acoustic attenuation, dB/(cm MHz), applied linearly in frequency.
        optical_absorption: mu_a at the laser wavelength, 1/m.  Sets the OA source depth
            1/mu_a and therefore the OA pulse bandwidth (a deep source is a slow source).
        oa_strength: relative OA source strength in [0, 1] (Grueneisen parameter times the
            absorbed optical fraction, normalised to black rubber = 1).  Transparent or white
            materials are ~0.
        description: what the entry stands for.
    """

    name: str
    density: float
    sound_speed: float
    attenuation: float
    optical_absorption: float
    oa_strength: float
    description: str = ''

    @property
    def impedance(self) -> float:
        """Characteristic acoustic impedance Z = rho c, Rayl."""
        return self.density * self.sound_speed

    def attenuation_np_per_m(self, freq_hz: float) -> float:
        """Attenuation at ``freq_hz`` in Np/m (1 dB/cm = 11.513 Np/m)."""
        return self.attenuation * 11.5129 * (freq_hz / 1e6)


def _m(name: str, rho: float, c: float, att: float, mua: float, oa: float, desc: str) -> Material:
    return Material(name, rho, c, att, mua, oa, desc)


# name, density, sound speed, attenuation dB/(cm MHz), mu_a 1/m, OA strength, description
MATERIALS: dict[str, Material] = {m.name: m for m in [
    _m('air', 1.204, 343.0, 0.0, 0.0, 0.0, 'air at 20 C (attenuation modelled in signals)'),
    _m('water', 998.0, 1482.0, 0.002, 14.0, 0.0, 'fresh water, 20 C; mu_a at 1064 nm'),
    _m('coke', 1040.0, 1500.0, 0.01, 60.0, 0.02,
       'cola: ~11 % sugar solution with caramel colour (estimate); slightly denser and '
       'faster than water, weak OA'),
    _m('lotion', 1000.0, 1520.0, 0.5, 30.0, 0.02,
       'conditioner / lotion: oil-in-water emulsion (estimate), white, scattering'),
    _m('pet', 1380.0, 2400.0, 3.0, 5.0, 0.01,
       'polyethylene terephthalate bottle wall: transparent, gives (almost) no OA'),
    _m('hdpe', 950.0, 2430.0, 2.0, 40.0, 0.03,
       'high-density polyethylene (conditioner bottle): white, low OA'),
    _m('pp', 905.0, 2660.0, 2.5, 300.0, 0.08,
       'polypropylene (coloured bottle cap), weakly absorbing'),
    _m('aluminum', 2700.0, 6320.0, 0.02, 1.2e8, 0.45,
       'aluminium alloy (6061), machined surface, strong reflector and moderate OA'),
    _m('steel', 7850.0, 5900.0, 0.05, 8.0e7, 0.55, 'carbon / tool steel, dark oxide'),
    _m('copper', 8930.0, 4660.0, 0.04, 1.0e8, 0.25, 'copper, highly reflective at 1064 nm'),
    _m('brass', 8500.0, 4430.0, 0.05, 1.0e8, 0.35, 'brass (CuZn37)'),
    _m('rubber', 1100.0, 1600.0, 8.0, 2.0e4, 1.0,
       'black (carbon-filled) rubber, the OA reference: strong OA, slow lossy medium'),
    _m('wood', 600.0, 4000.0, 6.0, 3.0e3, 0.6, 'dry hardwood along the grain, dark stain'),
    _m('pmma', 1190.0, 2750.0, 1.4, 2.0, 0.005, 'acrylic / PMMA, clear: no OA'),
    _m('abs', 1050.0, 2230.0, 4.0, 5.0e3, 0.8, 'black ABS plastic'),
    _m('paper', 800.0, 1500.0, 10.0, 500.0, 0.1,
       'paper / paperboard wrapping (estimate), printed'),
    _m('vinyl', 1300.0, 1700.0, 12.0, 1.0e3, 0.3,
       'PVC-vinyl eraser compound (estimate): plasticised, soft, lossy'),
    _m('glass', 2500.0, 5640.0, 0.2, 1.0, 0.0, 'soda-lime glass, clear'),
    _m('foam', 30.0, 350.0, 30.0, 1.0e3, 0.4, 'closed-cell polystyrene foam (estimate)'),
]}


def get_material(name: str) -> Material:
    """Look up a material by name; raises ``KeyError`` naming the known materials."""
    try:
        return MATERIALS[name]
    except KeyError:
        raise KeyError(f'unknown material {name!r}; known: {", ".join(sorted(MATERIALS))}'
                       ) from None


def material_names() -> list[str]:
    """All library material names, in table order."""
    return list(MATERIALS)
