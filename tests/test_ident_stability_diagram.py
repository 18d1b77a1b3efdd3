"""The stabilisation diagram: classes from order to order, physical clusters, JSON and plot."""

import json
import math

import numpy as np
import pytest
from ident_plants import add_noise, modal_plant, random_input
from test_ident_support import DT, plant, response, varying_square

from ident.cli import main
from ident.errors import OrderError
from ident.modal import freq_damping
from ident.orse import orse
from ident.stability_diagram import Pole, Tolerances, classify, mac, stabilization

PNG = b"\x89PNG\r\n\x1a\n"


def true_poles(lam, dt):
    """(freq, zeta, is_real) of each true pole, a pair counted once."""
    return [(*freq_damping(z, dt), z.imag == 0) for z in lam if z.imag >= 0]


def assert_separates(sd, lam, dt, f_tol=0.005, z_tol=0.1, real_tol=0.05):
    """Exactly one physical cluster per true pole; every other pole is in no cluster.

    A real pole's rate is estimated less well than a pair's frequency (``real_tol``).
    """
    truth = true_poles(lam, dt)
    assert len(sd.clusters) == len(truth)
    for f, z, real in truth:
        near = [c for c in sd.clusters if c.is_real == real
                and abs(c.freq_hz - f) <= (real_tol if real else f_tol) * f
                and (real or abs(c.zeta - z) <= z_tol * z)]
        assert len(near) == 1, (f, z, [(c.freq_hz, c.zeta) for c in sd.clusters])
    for poles in sd.poles:
        for p in poles:
            if p.cluster is None:
                continue
            c = sd.clusters[p.cluster]
            assert p.is_real == c.is_real
            assert any(mb.order == p.order and abs(mb.freq_hz - p.freq_hz) < 1e-12
                       for mb in c.members)
            # members stay near the cluster: within the resolution plus a few per cent
            res = sd.clustering.resolution_hz
            assert abs(p.freq_hz - c.freq_hz) <= res + (0.1 if c.is_real else 0.02) * c.freq_hz


@pytest.mark.parametrize("noise", [0.01, 0.05])
def test_rig_plant_true_poles_separate_from_computational_ones(noise):
    a, b, c, d, lam = plant()
    u = varying_square(1500, seed=1)
    y = add_noise(response(a, b, c, d, u), noise, seed=5)
    sd = stabilization(u, y, DT, range(2, 41), 100)
    assert sd.block_rows == 100
    # the support threshold comes from the data: 30 % of the best-supported cluster's
    best = max(c.count for c in sd.clustering.clusters)
    assert sd.min_count == max(3, math.ceil(0.3 * best))
    # the rigid-body pole (time constant 3.3 s) is estimated from 5 s of data
    assert_separates(sd, lam, DT, real_tol=0.05 if noise < 0.05 else 0.25)
    # the computational poles are plenty, and none of them is physical
    spare = sum(1 for poles in sd.poles for p in poles if p.cluster is None)
    assert spare > 150
    # the true poles are stable over most orders above the true order (10)
    assert min(c.count for c in sd.clusters) >= 22


def test_mimo_plant_at_another_rate():
    p = modal_plant([(30.0, 0.03), (120.0, 0.02), (260.0, 0.01)], reals=[-50.0], r=2, m=3,
                    rate=1000.0, seed=2)
    u = random_input(3000, 2, seed=3)
    y = add_noise(p.simulate(u), 0.02, seed=4)
    sd = stabilization(u, y, p.dt, range(2, 31))
    assert sd.block_rows == 150  # 5 x the largest order, shared by all orders
    assert_separates(sd, p.lam, p.dt)


def test_single_output_system():
    p = modal_plant([(1.5, 0.05), (6.0, 0.03)], r=1, m=1, rate=50.0, seed=1)
    u = random_input(1500, 1, seed=7, hold=1)
    y = add_noise(p.simulate(u), 0.05, seed=1)
    sd = stabilization(u, y, p.dt, range(2, 21))
    assert_separates(sd, p.lam, p.dt)


def test_one_decomposition_gives_each_orders_orse_poles():
    a, b, c, d, lam = plant()
    u = varying_square(1200, seed=2)
    y = add_noise(response(a, b, c, d, u), 0.01, seed=1)
    sd = stabilization(u, y, DT, [8, 12, 16], 60)
    for n in (8, 12, 16):
        w = np.linalg.eigvals(orse(u, y, n, 60).A)
        got = np.sort_complex(np.array([p.lam for p in sd.at(n)]))
        assert np.allclose(got, np.sort_complex(w[w.imag >= 0]), atol=1e-9)


def pole(f, z, shape=(1.0, 0.5), order=2, real=False, dt=0.01):
    if real:
        lam = np.exp(-2 * np.pi * f * dt)
    else:
        lam = np.exp((-z + 1j * np.sqrt(1 - z * z)) * 2 * np.pi * f * dt)
    ff, zz = freq_damping(lam, dt)
    return Pole(order, complex(lam), ff, zz, np.array(shape, dtype=complex))


def test_classes_follow_the_usual_tolerances():
    tol = Tolerances()
    before = [pole(10.0, 0.02), pole(20.0, 0.05, (1.0, -1.0)), pole(3.0, 1.0, real=True)]
    after = [
        pole(10.05, 0.0202),  # 0.5 % and 1 %: stable
        pole(20.1, 0.06, (1.0, -1.0)),  # damping off by 20 %: frequency and shape only
        pole(3.1, 1.0, real=True),  # a real pole's rate held to the damping tolerance (3 %)
        pole(40.0, 0.01),  # nothing near it: new
    ]
    got = {round(p.freq_hz, 2): p.cls for p in classify(after, before, tol)}
    assert got == {10.05: "stable", 20.1: "shape", 3.1: "stable", 40.0: "new"}
    twisted = classify([pole(10.05, 0.0202, (1.0, -0.5))], before, tol)[0]
    assert twisted.cls == "damping" and twisted.mac < 0.95  # mode shape changed
    far = classify([pole(10.2, 0.02)], before, tol)[0]
    assert far.cls == "new"  # 2 % away
    loose = classify([pole(10.2, 0.02)], before, Tolerances(freq=0.03))[0]
    assert loose.cls == "stable"
    assert mac(np.array([1, 1j]), np.array([1, -1j])) == pytest.approx(0.0)


def test_bad_settings():
    a, b, c, d, _ = plant()
    u = varying_square(600, seed=2)
    y = response(a, b, c, d, u)
    with pytest.raises(OrderError):
        Tolerances(mac=1.5)
    with pytest.raises(OrderError, match="greater than the order"):
        stabilization(u, y, DT, range(2, 30), 20)
    with pytest.raises(Exception, match="at least"):
        stabilization(u, y, DT, range(2, 60))


def test_command_lists_json_and_plots_the_diagram(capsys, tmp_path):
    a, b, c, d, lam = plant()
    u = varying_square(1500, seed=1)
    y = add_noise(response(a, b, c, d, u), 0.01, seed=5)
    np.savetxt(tmp_path / "d.csv", np.c_[u, y], delimiter=",",
               header="cmd,p,q,r,s", comments="")
    png = tmp_path / "sd.png"
    args = ["stabilization", str(tmp_path / "d.csv"), "--rate", "300", "--orders", "4-30"]
    capsys.readouterr()
    assert main([*args, "--plot", str(png), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert list(obj) == ["block_rows", "samples", "tolerances", "min_count", "orders",
                         "clustering", "clusters", "rejected", "singular_values"]
    assert set(obj["clustering"]) == {"distance", "min_support", "min_support_real",
                                     "resolution_hz", "candidates"}
    for c in obj["clusters"]:
        assert c["physical"] and len(c["members"]) == c["count"]
        assert sorted(mb["order"] for mb in c["members"]) == c["orders"]
        assert c["freq_std"] >= 0 and c["zeta_std"] >= 0
    assert all(not c["physical"] for c in obj["rejected"])
    assert obj["block_rows"] == 150 and [o["order"] for o in obj["orders"]] == list(range(4, 31))
    classes = {p["class"] for o in obj["orders"] for p in o["poles"]}
    assert classes <= {"new", "frequency", "damping", "shape", "stable"} and "stable" in classes
    assert all(list(c)[:3] == ["freq_hz", "zeta", "count"] for c in obj["clusters"])
    truth = true_poles(lam, DT)
    assert len(obj["clusters"]) == len(truth)
    assert all(c["count"] >= obj["min_count"] for c in obj["clusters"])
    assert png.read_bytes().startswith(PNG) and png.stat().st_size > 20000
    capsys.readouterr()
    assert main([*args, "--freq-tol", "0.02", "--mac", "0.9"]) == 0
    text = capsys.readouterr().out
    assert "physical poles (6;" in text and "frequency within 2%" in text
    assert " 8.9s*" in text or " 8.9s*" in text.replace("  ", " ")
    capsys.readouterr()
    assert main([*args, "--mac", "2"]) == 2
    assert "MAC threshold" in capsys.readouterr().err


def test_a_weaker_cluster_next_to_a_physical_one_is_its_shadow():
    """Step 5b: a resonance seen as two nearby poles at the same orders (a nonlinear rig's
    mode) keeps one physical cluster, the one found at more orders."""
    from ident.clustering import ClusterOptions, cluster_poles, robust_cut

    rng = np.random.default_rng(0)
    poles = []
    for order in range(2, 32):
        here = [pole(10.0 * (1 + 2e-4 * rng.standard_normal()), 0.02, order=order),
                pole(25.0 * (1 + 2e-4 * rng.standard_normal()), 0.01, (0.3, 1.0), order=order)]
        if 10 <= order < 24:  # the shadow: 0.3 % higher, a little more damped
            here.append(pole(10.03 * (1 + 2e-4 * rng.standard_normal()), 0.028, order=order))
        poles.append(here)
    grouped = cluster_poles(poles, 0.01, 6000, ClusterOptions(distance=0.02, min_support=5))
    assert [round(c.freq_hz) for c in grouped.physical] == [10, 25]
    shadow = [c for c in grouped.clusters if not c.physical]
    assert len(shadow) == 1 and shadow[0].count == 14 and "the same physical pole" in shadow[0].why
    # a cut below their distance (0.003 + 0.008): no shadow, both physical
    apart = cluster_poles(poles, 0.01, 6000, ClusterOptions(distance=0.008, min_support=5))
    assert [round(c.freq_hz, 1) for c in apart.physical] == [10.0, 10.0, 25.0]
    # the robust cut ignores a long lower tail of the nearest-neighbour distances
    ln = np.log(np.r_[np.full(50, 1e-3), np.full(10, 1e-6)])
    assert robust_cut(ln) == pytest.approx(1e-3) and math.exp(ln.mean() + 2 * ln.std()) > 0.01
