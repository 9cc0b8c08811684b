"""Verification runs of bench/peers_lib.py: the same settling scene in LIGGGHTS and LAMMPS.

    /work/main/.venv/bin/python bench/peers/verify.py [n] [steps] [--drum] [--out DIR]

Prints Cundall number, peak RSS and bytes/particle of each code, compares their kinetic
energy histories and final packing fractions, and writes a JSON summary to DIR (default
/tmp/hidem_peers_verify).
"""
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import peers_lib as p  # noqa: E402


def main(argv):
    args = [a for a in argv if not a.startswith("--")]
    drum = "--drum" in argv
    out = argv[argv.index("--out") + 1] if "--out" in argv else "/tmp/hidem_peers_verify"
    if "--out" in argv:
        args.remove(out)
    n = int(args[0]) if args else 2000
    steps = int(args[1]) if len(args) > 1 else 2000
    peers = p.ensure_peers()
    print("peers:", peers)
    if drum:
        r = 1.0e-3
        R = 15 * 2 * r
        sc = p.lattice_scene(n=n, radius=r, steps=steps, box_side=2 * R)
        # keep only the lattice points well inside the drum (axis x through the box centre)
        c = np.array([R, R])
        keep = np.hypot(sc["pos"][:, 1] - c[0], sc["pos"][:, 2] - c[1]) < R - 1.5 * r
        sc["pos"], sc["radius"] = sc["pos"][keep], sc["radius"][keep]
        sc["vel"] = sc["vel"][keep]
        sc["n"] = int(keep.sum())
        sc["box"] = ((0.0, 2 * R), (0.0, 2 * R), (0.0, 2 * R))
        sc["drum"] = dict(axis="x", radius=R, omega=2.0, center=(R, R))
    else:
        sc = p.lattice_scene(n=n, steps=steps)
    print(f"scene: n={sc['n']} dt={sc['dt']:.4g} s steps={steps} skin={sc['skin']:.3g} m "
          f"box={[tuple(round(x, 5) for x in b) for b in sc['box']]}"
          + (f" drum={sc['drum']}" if drum else ""))
    res = {}
    for code in ("liggghts", "lammps"):
        if not peers.get(code):
            print(code, "missing")
            continue
        r = p.run_peer(code, sc, os.path.join(out, f"{code}_{'drum' if drum else 'box'}_{n}"))
        res[code] = r
        phi = None if drum else p.packing_fraction(r["final_positions"], sc["radius"], sc["box"])
        zt = np.sort(r["final_positions"][:, 2])[-max(1, sc["n"] // 20):].mean()
        d = 2 * float(np.mean(sc["radius"]))
        r["packing_fraction_core"] = None if drum or zt < 6 * d else p.packing_fraction(
            r["final_positions"], sc["radius"], sc["box"], z_range=(2 * d, zt - 2 * d))
        r["packing_fraction"] = phi
        print(f"{code:9s} {r['version']}: {r['seconds']:.3f} s loop, "
              f"Cundall {r['cundall_number']:.4g} /s, peak RSS {r['peak_rss_bytes'] / 2**20:.1f} MiB "
              f"({r['bytes_per_particle']:.0f} B/particle, net {r['bytes_per_particle_net']:.0f}), "
              f"reported {r['reported_mbytes']} MB, KE max {r['ke_history']['ke'].max():.4g} J, "
              f"KE end {r['ke_history']['ke'][-1]:.4g} J"
              + ("" if phi is None else f", packing fraction {phi:.4f}")
              + ("" if r["packing_fraction_core"] is None else
                 f" (slab 2d above floor to 2d below top: {r['packing_fraction_core']:.4f})"))
    if len(res) == 2:
        a, b = res["liggghts"]["ke_history"], res["lammps"]["ke_history"]
        m = min(len(a["ke"]), len(b["ke"]))
        ka, kb = a["ke"][:m], b["ke"][:m]
        rel = np.abs(ka - kb) / max(ka.max(), kb.max())
        print(f"KE histories: max |dKE| / max KE = {rel.max():.3g}, mean {rel.mean():.3g}")
        for k in np.linspace(0, m - 1, 11).astype(int):
            print(f"  t={a['time'][k]:.5f} s  KE liggghts {ka[k]:.5g}  lammps {kb[k]:.5g}  "
                  f"rot {a['ke_rot'][k]:.3g} / {b['ke_rot'][k]:.3g}")
        dx = np.linalg.norm(res["liggghts"]["final_positions"] - res["lammps"]["final_positions"],
                            axis=1)
        print(f"final positions: median |dx| = {np.median(dx):.3g} m, max {dx.max():.3g} m")
    os.makedirs(out, exist_ok=True)
    summ = {c: {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r.items()
                if k not in ("final_positions", "final_velocities", "final_ids", "ke_history")}
            for c, r in res.items()}
    for c, r in res.items():
        summ[c]["ke_history"] = {k: v.tolist() for k, v in r["ke_history"].items()}
    with open(os.path.join(out, f"summary_{'drum' if drum else 'box'}_{n}.json"), "w") as fh:
        json.dump(summ, fh, indent=1, default=str)
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
