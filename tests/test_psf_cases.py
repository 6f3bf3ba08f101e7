"""Seed 002's closed-loop case studies (§3.4): the PSF laws and the constrained GPC against
the seed's Tables 3.1-3.3, Fig. 3.8 and the special unstable case of §3.4.4."""

import math

import numpy as np
import pytest

from sprayer_sim.demos import psf_cases
from sprayer_sim.demos.psf_cases import (CONTROLLERS, figures, INTEGRATING, run_all, settling_time,
                                         SPECIAL, STABLE, UNSTABLE)


@pytest.fixture(scope='module')
def runs():
    return {case.name: run_all(case) for case in (STABLE, UNSTABLE, INTEGRATING)}


@pytest.mark.parametrize('case', [UNSTABLE, INTEGRATING], ids=lambda c: c.name)
@pytest.mark.parametrize('controller', CONTROLLERS)
def test_tables_3_2_and_3_3(runs, case, controller):
    """Overshoot within 0.2 points, both settling times within one sample, every technique.

    Table 3.2 prints 3.1 % for Sat and GPC where this measures 3.27 %, the largest gap of
    all three tables (docs/seeds.md#case-studies-34-tables-31-33 recomputes 3.3 %: a typo)."""
    overshoot, settle_ref, settle_dist = figures(runs[case.name][controller])
    seed_os, seed_ref, seed_dist = case.seed[controller]
    assert overshoot == pytest.approx(seed_os, abs=0.2)
    assert settle_ref == pytest.approx(seed_ref, abs=case.sample_time_s + 1e-9)
    assert settle_dist == pytest.approx(seed_dist, abs=case.sample_time_s + 1e-9)


@pytest.mark.parametrize('controller', CONTROLLERS)
def test_table_3_1_overshoot(runs, controller):
    """The stable case on the real plant: overshoot within 0.2 points. (Table 3.1's settling
    times are not checked: they are not multiples of Ts = 0.15 s and contradict the seed's
    own text, which calls the incremental law the best at rejecting the disturbance while
    the table gives it 0.9 s against 0.4 s for Sat and GPC.)"""
    overshoot, _, _ = figures(runs['stable'][controller])
    assert overshoot == pytest.approx(STABLE.seed[controller][0], abs=0.2)


def test_fig_3_8_saturation_law_is_close_to_the_gpc(runs):
    """Seed Fig. 3.8: the largest |Δy| between PSF + Sat and the constrained GPC is about
    0.01 and the largest |Δu| about 0.06 (read off the figure)."""
    sat, gpc = runs['stable']['psf_sat'], runs['stable']['exact']
    assert np.max(np.abs(sat.y - gpc.y)) == pytest.approx(0.01, abs=0.003)
    assert np.max(np.abs(sat.u - gpc.u)) == pytest.approx(0.06, abs=0.01)


def test_the_anti_windup_laws_beat_the_plain_psf_and_keep_the_bounds(runs):
    for case_runs in runs.values():
        case = next(iter(case_runs.values())).case
        plain = figures(case_runs['psf_none'])[0]
        for name, run in case_runs.items():
            assert not run.diverged
            assert np.all(run.u <= case.u_max) and np.all(run.u >= case.u_min)
            assert abs(run.y[-1] - case.ref_amp) < 1e-3              # no offset
            if name != 'psf_none':
                assert figures(run)[0] < plain
        # The plain PSF's own input runs away past the bound: its windup.
        assert np.max(case_runs['psf_none'].u_law) > case.u_max + 0.1


@pytest.mark.parametrize('lam', [0.1, 0.5])
def test_special_case_only_the_saturation_law_keeps_the_plant(lam):
    """Seed §3.4.4: e^-s/(s² - 1); only the GPC and PSF + Sat control it, for λ = 0.1 and
    for λ = 0.5; the seed quotes λ = 0.1: GPC 4.6 %, settling 8.2 s, PSF + Sat 16.6 %,
    10.2 s (settling counted from t = 0)."""
    runs = run_all(SPECIAL, lam)
    for name in ('psf_none', 'psf_incremental', 'psf_output_mod'):
        assert runs[name].diverged, name
    for name in ('psf_sat', 'exact'):
        run = runs[name]
        assert not run.diverged and abs(run.y[-1] - 1.0) < 1e-6
        if lam == 0.1:
            overshoot, settle, _ = figures(run)
            seed_os, seed_settle, _ = SPECIAL.seed[name]
            assert overshoot == pytest.approx(seed_os, abs=0.2)
            assert settle == pytest.approx(seed_settle, abs=SPECIAL.sample_time_s + 1e-9)
    if lam == 0.5:
        # "practically the same as the GPC for the reference, the GPC rejects faster".
        sat, gpc = figures(runs['psf_sat']), figures(runs['exact'])
        assert sat[0] == pytest.approx(gpc[0], abs=0.05) and sat[1] == gpc[1]
        assert gpc[2] < sat[2]


def test_settling_time_definition():
    t = np.arange(10.0)
    y = np.array([0, 0.5, 1.2, 0.9, 1.04, 0.97, 1.0, 1.06, 1.0, 1.0])
    # Last sample outside ±5 % of 1 is t = 7; settled from t = 8, counted from t0 = 1.
    assert settling_time(t, y, 1.0, math.inf, 1.0) == 7.0
    assert settling_time(t, y, 8.0, math.inf, 1.0) == 0.0
    assert settling_time(t, np.r_[y[:-1], 2.0], 1.0, math.inf, 1.0) == math.inf
    assert settling_time(t, y, 1.0, 7.0, 1.0) == 3.0          # window ends before t = 7


def test_the_cases_print_their_tables(capsys, tmp_path):
    png = tmp_path / 'cases.png'
    assert psf_cases.main(['--plot', str(png)]) == 0
    out = capsys.readouterr().out
    for case in psf_cases.CASES.values():
        assert case.title in out
    assert out.count('diverged') == 9                 # 3 laws x 3 columns, special case
    assert png.read_bytes()[:4] == b'\x89PNG'
