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

__all__ = ['Material', 'MATERIALS', 'OA_REF', 'get_material', 'material_names']


# Gamma * absorptance of the OA reference (machined aluminium, the Table I material) maps to
# an ``oa_strength`` of 0.45, the value the Table I calibration of ``SensorModel.oa_gain`` uses.
OA_REF = 2.0 * 0.15 / 0.45


@dataclass(frozen=True)
class Material:
    """Physical constants of one material.

    Attributes:
        name: library key (lower case).
        density: kg/m^3.
        sound_speed: longitudinal sound speed, m/s.
        attenuation: acoustic attenuation, dB/(cm MHz), applied linearly in frequency.  It also
            gives the (constant) loss tangent of the complex impedance, see ``impedance_complex``.
        optical_absorption: mu_a at the laser wavelength, 1/m.  Sets the OA source depth
            1/mu_a and therefore the OA pulse duration tau = 1/(mu_a c).
        grueneisen: Grueneisen parameter Gamma = beta c^2 / C_p (dimensionless).
        absorptance: fraction of the incident laser fluence absorbed by a thick piece
            (1 - optical reflectance; transparent materials ~0).
        roughness: rms surface height sigma_r, m (Kirchhoff / Rayleigh loss of the US echo).
        description: what the entry stands for.
    """

    name: str
    density: float
    sound_speed: float
    attenuation: float
    optical_absorption: float
    grueneisen: float
    absorptance: float
    roughness: float
    description: str = ''

    @property
    def impedance(self) -> float:
        """Characteristic acoustic impedance Z = rho c, Rayl."""
        return self.density * self.sound_speed

    @property
    def loss_tangent(self) -> float:
        """alpha c / omega for the linear-in-f attenuation (frequency independent)."""
        return self.attenuation * 11.5129 * self.sound_speed / (2 * 3.141592653589793 * 1e6)

    @property
    def impedance_complex(self) -> complex:
        """Viscoelastic impedance Z* = rho c* = Z / (1 - j alpha c / omega) (k* = w/c - j alpha)."""
        return self.impedance / (1.0 - 1j * self.loss_tangent)

    @property
    def oa_strength(self) -> float:
        """Relative OA source strength Gamma x absorptance, aluminium (Table I) = 0.45."""
        return self.grueneisen * self.absorptance / OA_REF

    def attenuation_np_per_m(self, freq_hz: float) -> float:
        """Attenuation at ``freq_hz`` in Np/m (1 dB/cm = 11.513 Np/m)."""
        return self.attenuation * 11.5129 * (freq_hz / 1e6)


def _m(name: str, rho: float, c: float, att: float, mua: float, gam: float, absorb: float,
       rough_um: float, desc: str) -> Material:
    return Material(name, rho, c, att, mua, gam, absorb, rough_um * 1e-6, desc)


# name, density, sound speed, attenuation dB/(cm MHz), mu_a 1/m, Grueneisen, absorptance,
# rms roughness um, description
MATERIALS: dict[str, Material] = {m.name: m for m in [
    _m('air', 1.204, 343.0, 0.0, 0.0, 0.0, 0.0, 0.0,
       'air at 20 C (attenuation modelled in signals)'),
    _m('water', 998.0, 1482.0, 0.002, 14.0, 0.11, 0.0, 0.0, 'fresh water, 20 C; mu_a at 1064 nm'),
    _m('coke', 1040.0, 1500.0, 0.01, 60.0, 0.12, 0.05, 0.0,
       'cola: ~11 % sugar solution with caramel colour (estimate); slightly denser and '
       'faster than water, weak OA'),
    _m('lotion', 1000.0, 1520.0, 0.5, 30.0, 0.15, 0.04, 0.0,
       'conditioner / lotion: oil-in-water emulsion (estimate), white, scattering'),
    _m('pet', 1380.0, 2400.0, 3.0, 5.0, 0.6, 0.01, 0.2,
       'polyethylene terephthalate bottle wall: transparent, gives (almost) no OA; blown, smooth'),
    _m('hdpe', 950.0, 2430.0, 2.0, 40.0, 0.9, 0.03, 1.0,
       'high-density polyethylene (conditioner bottle): white, low OA'),
    _m('pp', 905.0, 2660.0, 2.5, 300.0, 0.8, 0.07, 1.0,
       'polypropylene (coloured bottle cap), weakly absorbing'),
    _m('aluminum', 2700.0, 6320.0, 0.02, 1.2e8, 2.0, 0.15, 1.0,
       'aluminium alloy (6061), fine-machined: strong reflector, moderate OA'),
    _m('steel', 7850.0, 5900.0, 0.05, 8.0e7, 1.7, 0.28, 3.0,
       'carbon / tool steel, dark oxide, milled'),
    _m('copper', 8930.0, 4660.0, 0.04, 1.0e8, 2.0, 0.04, 0.5,
       'copper, polished, highly reflective at 1064 nm'),
    _m('brass', 8500.0, 4430.0, 0.05, 1.0e8, 1.9, 0.07, 5.0, 'brass (CuZn37), turned'),
    _m('rubber', 1100.0, 1600.0, 8.0, 5.0e4, 1.0, 0.95, 12.0,
       'black (carbon-filled) rubber: strong short OA, slow lossy viscoelastic medium'),
    _m('wood', 600.0, 4000.0, 6.0, 1.0e3, 0.3, 0.6, 20.0,
       'dry hardwood along the grain, dark stain: deep (slow) OA source, rough'),
    _m('pmma', 1190.0, 2750.0, 1.4, 2.0, 1.0, 0.002, 0.5, 'acrylic / PMMA, clear: no OA'),
    _m('abs', 1050.0, 2230.0, 4.0, 1.0e4, 0.96, 0.95, 1.0, 'black ABS plastic, moulded'),
    _m('paper', 800.0, 1500.0, 10.0, 1.0e4, 0.4, 0.4, 6.0,
       'printed paperboard sleeve (estimate): ink absorbs within ~0.1 mm'),
    _m('vinyl', 1300.0, 1700.0, 12.0, 300.0, 0.5, 0.3, 12.0,
       'white PVC-vinyl eraser compound (estimate): plasticised, soft, lossy, matte cut face'),
    _m('glass', 2500.0, 5640.0, 0.2, 1.0, 0.5, 0.0, 0.05, 'soda-lime glass, clear'),
    _m('foam', 30.0, 350.0, 30.0, 1.0e3, 0.3, 0.5, 50.0,
       'closed-cell polystyrene foam (estimate)'),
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
