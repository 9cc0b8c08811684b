"""Single-contact checks of the LIGGGHTS / LAMMPS parameter mapping in bench/peers_lib.py.

    /work/main/.venv/bin/python bench/peers/checks.py [--out DIR]

Prints, for each code: the restitution of a head-on pair and wall impact (damping_match
'exact' and 'native'), the resting overlap of a sphere on the floor against the Hertz value
(wall stiffness, rigid and 'same' walls), the sliding-to-rolling speed on the floor (5/7),
and the speed of a sphere dragged by a rotating drum (2/7 of the surface speed). About 30 s.
"""
import math
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import peers_lib as p  # noqa: E402

R_P, E, NU, RHO = 1.0e-3, 1.0e7, 0.25, 2500.0
BASE = dict(density=RHO, young=E, poisson=NU, restitution=0.5, friction=0.5, skin=1.0e-4,
            thermo_every=100)
T_R = p.rayleigh_time(R_P, RHO, E, NU)


def restitution(code, out, match):
    v0 = 0.5
    sc = dict(BASE, n=2, radius=[R_P, R_P], gravity=(0, 0, 0), dt=0.02 * T_R, steps=3000,
              pos=[[0.01 - 1.2e-3, 0.01, 0.01], [0.01 + 1.2e-3, 0.01, 0.01]],
              vel=[[v0, 0, 0], [-v0, 0, 0]], box=((0, .02), (0, .02), (0, .02)),
              damping_match=match)
    pp = p.run_peer(code, sc, os.path.join(out, f"{code}_cor_pp"))["final_velocities"][1, 0] / v0
    sc.update(n=1, radius=[R_P], pos=[[0.01, 0.01, 1.2e-3]], vel=[[0, 0, -v0]])
    pw = p.run_peer(code, sc, os.path.join(out, f"{code}_cor_pw"))["final_velocities"][0, 2] / v0
    return pp, pw


def resting_overlap(code, out, wall):
    m = 4.0 / 3.0 * math.pi * R_P ** 3 * RHO
    estar = E / (1 - NU ** 2) if wall == "rigid" else E / (2 * (1 - NU ** 2))
    expected = (m * 9.81 / (4.0 / 3.0 * estar * math.sqrt(R_P))) ** (2.0 / 3.0)
    sc = dict(BASE, n=1, pos=[[0.01, 0.01, R_P]], radius=[R_P], gravity=(0, 0, -9.81),
              box=((0, .02), (0, .02), (0, .02)), dt=0.05 * T_R, steps=20000,
              wall_material=wall)
    r = p.run_peer(code, sc, os.path.join(out, f"{code}_rest"))
    return (R_P - r["final_positions"][0, 2]) / expected


def slide_to_roll(code, out):
    sc = dict(BASE, n=1, pos=[[0.01, 0.02, R_P - 3.7e-7]], radius=[R_P], vel=[[0.1, 0, 0]],
              gravity=(0, 0, -9.81), box=((0, .04), (0, .04), (0, .04)), dt=0.02 * T_R,
              steps=6000)
    return p.run_peer(code, sc, os.path.join(out, f"{code}_slide"))["final_velocities"][0, 0] / 0.1


def drum_drag(code, out):
    R, w = 0.03, 2.0
    sc = dict(BASE, n=1, pos=[[0.0, -R + R_P, 0.005]], radius=[R_P], gravity=(0, -9.81, 0),
              skin=2e-4, box=((-R, R), (-R, R), (0, 0.01)), dt=1.7e-5, steps=300,
              drum=dict(axis="z", radius=R, omega=w, center=(0.0, 0.0)))
    v = p.run_peer(code, sc, os.path.join(out, f"{code}_drum"))["final_velocities"][0, 0]
    return v / (w * R)


def main(argv):
    out = argv[argv.index("--out") + 1] if "--out" in argv else "/tmp/hidem_peers_checks"
    peers = p.ensure_peers()
    print(f"e = 0.5 target; alpha and what each code is handed: {p.damping_inputs(0.5)}")
    for code in ("liggghts", "lammps"):
        if not peers.get(code):
            print(code, "missing")
            continue
        ex, na = restitution(code, out, "exact"), restitution(code, out, "native")
        print(f"{code:9s} restitution pair/wall: exact {ex[0]:.5f}/{ex[1]:.5f}  "
              f"native {na[0]:.5f}/{na[1]:.5f}  (0.5; -0.3 % from dt = 0.02 t_R)")
        print(f"{code:9s} resting overlap / Hertz: rigid wall {resting_overlap(code, out, 'rigid'):.6f}"
              f"  same-material wall {resting_overlap(code, out, 'same'):.6f}  (1)")
        print(f"{code:9s} slide -> roll v/v0 {slide_to_roll(code, out):.6f}  (5/7 = 0.714286)")
        print(f"{code:9s} drum drag v/(omega R) after 300 steps {drum_drag(code, out):.5f}  "
              f"(2/7 = 0.28571 once rolling)")


if __name__ == "__main__":
    main(sys.argv[1:])
