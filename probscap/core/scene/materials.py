"""Materials: Hounsfield units and linear attenuation, their energy dependence, and a kVp spectrum.

Attenuation data
----------------
Mass attenuation coefficients mu/rho (cm^2/g, coherent scattering included)
of water (liquid), cortical bone (ICRU-44, 1.92 g/cm^3), dry air (near sea
level) and aluminium, at 10-150 keV, from NIST Standard Reference Database
126 (J. H. Hubbell and S. M. Seltzer, "Tables of X-Ray Mass Attenuation
Coefficients and Mass Energy-Absorption Coefficients", NISTIR 5632, 1995,
tables 3 and 4; https://www.nist.gov/pml/x-ray-mass-attenuation-coefficients).
Between the tabulated energies mu/rho is interpolated linearly in
log(mu/rho) against log(E), as NIST recommends away from absorption edges
(none of these materials has an edge above 10 keV).

A material is a mixture of these basis materials, each with its partial
density (g/cm^3), so ``mu(E) = sum_b rho_b (mu/rho)_b(E)``, in 1/mm here.

Hounsfield units
----------------
``HU = 1000 (mu - mu_water) / mu_water`` at the energy of the scan, so
``mu = mu_water(E) (1 + HU / 1000)`` (the dissertation's eq. 3.20 with its
factor 10^-3 corrected to 10^3). For energy-dependent (polyenergetic)
rendering a HU value is split into water and cortical bone as in
two-material CT decomposition: HU <= 0 is water of density
``1 + HU / 1000`` (air at -1000); HU > 0 is water plus the fraction of bone
that gives the same attenuation at the reference energy.

Spectrum
--------
:func:`kvp_spectrum` is Kramers' law for the bremsstrahlung photon fluence
of a thick tungsten target, ``Phi(E) ~ (kVp - E) / E`` (H. A. Kramers,
Phil. Mag. 46, 836, 1923), hardened by an aluminium filter of the given
thickness (``exp(-mu_Al(E) t)``); characteristic lines are left out. It is a
simple model, meant for beam-hardening *effects*, not for dosimetry.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from probscap._util.validation import check_positive
from probscap.errors import InputError

__all__ = [
    "ENERGIES_KEV",
    "MASS_ATTENUATION",
    "DENSITY",
    "Material",
    "MATERIALS",
    "material",
    "mass_attenuation",
    "mu_water",
    "hu_to_mu",
    "mu_to_hu",
    "kvp_spectrum",
    "Spectrum",
]

#: Tabulated photon energies, keV.
ENERGIES_KEV = np.array([10.0, 15.0, 20.0, 30.0, 40.0, 50.0, 60.0, 80.0, 100.0, 150.0])

#: mu/rho in cm^2/g at :data:`ENERGIES_KEV` (NIST SRD 126, tables 3 and 4).
MASS_ATTENUATION: dict[str, np.ndarray] = {
    "water": np.array([5.329, 1.673, 0.8096, 0.3756, 0.2683, 0.2269, 0.2059, 0.1837, 0.1707, 0.1505]),
    "bone_cortical": np.array([28.51, 9.032, 4.001, 1.331, 0.6655, 0.4242, 0.3148, 0.2229, 0.1855, 0.1480]),
    "air": np.array([5.120, 1.614, 0.7779, 0.3538, 0.2485, 0.2080, 0.1875, 0.1662, 0.1541, 0.1356]),
    "aluminium": np.array([26.23, 7.955, 3.441, 1.128, 0.5685, 0.3681, 0.2778, 0.2018, 0.1704, 0.1378]),
}

#: Nominal densities, g/cm^3 (NIST SRD 126, tables 1 and 2).
DENSITY: dict[str, float] = {"water": 1.0, "bone_cortical": 1.92, "air": 1.205e-3, "aluminium": 2.699}


def mass_attenuation(basis: str, energy_kev) -> np.ndarray:
    """mu/rho (cm^2/g) of a basis material at energies (keV), log-log interpolated."""
    if basis not in MASS_ATTENUATION:
        raise InputError(f"unknown basis material {basis!r}; known: {', '.join(MASS_ATTENUATION)}")
    E = np.asarray(energy_kev, dtype=float)
    if np.any(E < ENERGIES_KEV[0]) or np.any(E > ENERGIES_KEV[-1]):
        raise InputError(
            f"photon energy {np.min(E):g}-{np.max(E):g} keV lies outside the tabulated "
            f"{ENERGIES_KEV[0]:g}-{ENERGIES_KEV[-1]:g} keV; choose an energy (or kVp) in that range"
        )
    return np.exp(np.interp(np.log(E), np.log(ENERGIES_KEV), np.log(MASS_ATTENUATION[basis])))


def mu_water(energy_kev) -> np.ndarray:
    """Linear attenuation of water (1/mm) at energies (keV)."""
    return DENSITY["water"] * mass_attenuation("water", energy_kev) / 10.0


@dataclass(frozen=True)
class Material:
    """A mixture of basis materials.

    Parameters
    ----------
    name : str
    composition : dict of str to float
        Basis material -> partial density, g/cm^3.
    """

    name: str
    composition: dict = field(default_factory=dict)

    def __post_init__(self):
        for b, rho in self.composition.items():
            if b not in MASS_ATTENUATION:
                raise InputError(
                    f"material {self.name!r}: unknown basis material {b!r}; known: {', '.join(MASS_ATTENUATION)}"
                )
            if not (np.isfinite(rho) and rho >= 0):
                raise InputError(f"material {self.name!r}: partial density of {b!r} must be >= 0 g/cm^3, got {rho!r}")

    def mu(self, energy_kev) -> np.ndarray:
        """Linear attenuation (1/mm) at energies (keV); same shape as ``energy_kev``."""
        E = np.asarray(energy_kev, dtype=float)
        total = np.zeros_like(E)
        for b, rho in self.composition.items():
            total = total + rho * mass_attenuation(b, E) / 10.0
        return total

    def hu(self, energy_kev: float) -> float:
        """The material's CT number at ``energy_kev``."""
        return float(mu_to_hu(self.mu(energy_kev), energy_kev))

    @classmethod
    def from_hu(cls, hu: float, *, reference_kev: float = 60.0, name: str | None = None) -> Material:
        """Water/bone mixture with CT number ``hu`` at ``reference_kev`` (see the module text)."""
        h = float(hu)
        if not np.isfinite(h) or h < -1000.0:
            raise InputError(f"a CT number must be >= -1000 HU (air), got {hu!r}")
        label = name or f"HU {h:g}"
        if h <= 0:
            return cls(label, {"water": 1.0 + h / 1000.0})
        mw = float(mu_water(reference_kev))
        mb = float(DENSITY["bone_cortical"] * mass_attenuation("bone_cortical", reference_kev) / 10.0)
        target = mw * (1.0 + h / 1000.0)
        f = (target - mw) / (mb - mw)
        if f <= 1.0:
            return cls(label, {"water": 1.0 - f, "bone_cortical": DENSITY["bone_cortical"] * f})
        return cls(label, {"bone_cortical": DENSITY["bone_cortical"] * target / mb})

    @classmethod
    def from_mu(cls, mu_per_mm: float, energy_kev: float, *, like: str = "water", name: str | None = None) -> Material:
        """A material of linear attenuation ``mu_per_mm`` at ``energy_kev``, with the energy dependence of basis
        ``like``."""
        mu = check_positive(mu_per_mm, "mu_per_mm", strict=False)
        rho = mu / (mass_attenuation(like, energy_kev) / 10.0)
        return cls(name or f"mu {mu:g}/mm at {energy_kev:g} keV", {like: float(rho)})


#: Named materials a scene may use.
MATERIALS: dict[str, Material] = {
    "bone": Material("bone", {"bone_cortical": DENSITY["bone_cortical"]}),
    "water": Material("water", {"water": 1.0}),
    "soft_tissue": Material("soft_tissue", {"water": 1.0}),
    "air": Material("air", {"air": DENSITY["air"]}),
    "aluminium": Material("aluminium", {"aluminium": DENSITY["aluminium"]}),
}


def material(name: str) -> Material:
    """A named material from :data:`MATERIALS`."""
    if name not in MATERIALS:
        raise InputError(
            f"unknown material {name!r}; known materials: {', '.join(MATERIALS)} (or give `hu` or `mu_per_mm` instead)"
        )
    return MATERIALS[name]


def hu_to_mu(hu, energy_kev: float) -> np.ndarray:
    """Linear attenuation (1/mm) of CT numbers at ``energy_kev``: ``mu_w (1 + HU/1000)``, clipped at 0."""
    return np.maximum(float(mu_water(energy_kev)) * (1.0 + np.asarray(hu, dtype=float) / 1000.0), 0.0)


def mu_to_hu(mu, energy_kev: float) -> np.ndarray:
    """CT numbers of linear attenuations (1/mm) at ``energy_kev``."""
    mw = float(mu_water(energy_kev))
    return 1000.0 * (np.asarray(mu, dtype=float) - mw) / mw


@dataclass(frozen=True)
class Spectrum:
    """A discrete photon spectrum.

    Parameters
    ----------
    energies_kev : ndarray of shape (E,), keV
    weights : ndarray of shape (E,)
        Detector-weighted fluence per bin, summing to 1 (for an energy-
        integrating detector the photon fluence times the energy).
    """

    energies_kev: np.ndarray
    weights: np.ndarray

    @property
    def mean_energy_kev(self) -> float:
        return float(np.sum(self.energies_kev * self.weights))


def kvp_spectrum(
    kvp: float, *, filtration_mm_al: float = 2.5, bin_kev: float = 1.0, detector: str = "energy_integrating"
) -> Spectrum:
    """Kramers' bremsstrahlung spectrum at ``kvp`` filtered by aluminium.

    Parameters
    ----------
    kvp : float
        Tube voltage, kV (20-150).
    filtration_mm_al : float
        Aluminium filter thickness, mm.
    bin_kev : float
        Energy bin width, keV.
    detector : {"energy_integrating", "photon_counting"}
        Weight each bin by photon energy (integrating) or by photon count.

    Returns
    -------
    Spectrum
        Bins from 10 keV to ``kvp``; weights sum to 1.
    """
    kvp = check_positive(kvp, "kvp")
    if not 20.0 <= kvp <= ENERGIES_KEV[-1]:
        raise InputError(
            f"parameter `kvp` must lie in 20-{ENERGIES_KEV[-1]:g} kV (the tabulated attenuation range), got {kvp!r}"
        )
    t_al = check_positive(filtration_mm_al, "filtration_mm_al", strict=False)
    step = check_positive(bin_kev, "bin_kev")
    if detector not in ("energy_integrating", "photon_counting"):
        raise InputError(f"parameter `detector` must be 'energy_integrating' or 'photon_counting', got {detector!r}")
    edges = np.arange(ENERGIES_KEV[0], kvp + 1e-9, step)
    if len(edges) < 2:
        edges = np.array([ENERGIES_KEV[0], kvp])
    E = 0.5 * (edges[:-1] + edges[1:])
    phi = (kvp - E) / E * np.exp(-DENSITY["aluminium"] * mass_attenuation("aluminium", E) / 10.0 * t_al)
    w = phi * E if detector == "energy_integrating" else phi
    total = w.sum()
    if not total > 0:
        raise InputError(f"the {kvp:g} kVp spectrum behind {t_al:g} mm Al has no photons left; use less filtration")
    return Spectrum(E, w / total)
