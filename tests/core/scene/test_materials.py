"""Materials: NIST values, HU <-> attenuation, the water/bone split of HU, the Kramers spectrum."""

import numpy as np
import pytest

from probscap.core.scene.materials import (
    DENSITY,
    ENERGIES_KEV,
    MASS_ATTENUATION,
    MATERIALS,
    Material,
    hu_to_mu,
    kvp_spectrum,
    mass_attenuation,
    material,
    mu_to_hu,
    mu_water,
)
from probscap.errors import InputError


def test_tabulated_values_are_returned_at_the_nodes_and_interpolated_log_log_between():
    for b, table in MASS_ATTENUATION.items():
        assert np.allclose(mass_attenuation(b, ENERGIES_KEV), table, rtol=1e-12)
    # halfway in log E, the interpolant is the geometric mean of the neighbours
    e = np.sqrt(40.0 * 50.0)
    assert mass_attenuation("water", e) == pytest.approx(np.sqrt(0.2683 * 0.2269), rel=1e-12)
    # attenuation falls with energy for every basis material in 10-150 keV (no edges there)
    for b in MASS_ATTENUATION:
        assert np.all(np.diff(MASS_ATTENUATION[b]) < 0)
    with pytest.raises(InputError, match="outside the tabulated"):
        mass_attenuation("water", 5.0)


def test_hounsfield_units_round_trip_and_anchor_water_and_air():
    E = 60.0
    assert hu_to_mu(0.0, E) == pytest.approx(mu_water(E))
    assert hu_to_mu(-1000.0, E) == 0.0
    mu = np.array([0.0, 0.01, 0.0206, 0.05])
    assert np.allclose(hu_to_mu(mu_to_hu(mu, E), E), mu)
    assert MATERIALS["water"].hu(E) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("hu", [-1000.0, -300.0, 0.0, 400.0, 1000.0, 2500.0])
def test_material_from_hu_has_that_ct_number_at_the_reference_energy(hu):
    m = Material.from_hu(hu, reference_kev=60.0)
    assert m.hu(60.0) == pytest.approx(hu, abs=1e-6)
    assert all(rho >= 0 for rho in m.composition.values())
    with pytest.raises(InputError):
        Material.from_hu(-1001.0)


def test_bone_hardens_more_than_water():
    """The bone/water attenuation ratio falls with energy over the diagnostic range (photoelectric effect of
    calcium)."""
    bone, water = MATERIALS["bone"], MATERIALS["water"]
    E = ENERGIES_KEV[ENERGIES_KEV >= 15.0]
    r = bone.mu(E) / water.mu(E)
    assert np.all(np.diff(r) < 0)
    assert bone.mu(60.0) == pytest.approx(DENSITY["bone_cortical"] * 0.3148 / 10.0)


def test_material_from_mu():
    m = Material.from_mu(0.03, 50.0, like="water")
    assert m.mu(50.0) == pytest.approx(0.03)
    with pytest.raises(InputError, match="unknown material"):
        material("kryptonite")


def test_kramers_spectrum():
    s = kvp_spectrum(80.0, filtration_mm_al=2.5)
    assert s.weights.sum() == pytest.approx(1.0) and np.all(s.weights >= 0)
    assert s.energies_kev.min() > 10.0 and s.energies_kev.max() < 80.0
    # more filtration hardens the beam; the mean lies well below the peak voltage
    assert kvp_spectrum(80.0, filtration_mm_al=6.0).mean_energy_kev > s.mean_energy_kev > 30.0
    assert kvp_spectrum(120.0).mean_energy_kev > s.mean_energy_kev
    # photon counting weights low energies more than energy integrating
    assert kvp_spectrum(80.0, detector="photon_counting").mean_energy_kev < s.mean_energy_kev
    with pytest.raises(InputError, match="20-150"):
        kvp_spectrum(200.0)
