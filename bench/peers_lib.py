"""Run one DEM scene in the peer codes LIGGGHTS and LAMMPS for the hidem benchmark.

numpy + standard library only. The input scripts are the templates in bench/peers/
(``liggghts_box.in``, ``liggghts_drum.in``, ``lammps_box.in``, ``lammps_drum.in``); see
bench/peers/README.md for the parameter mapping and the caveats.

A scene is a dict (SI units):

    n            number of particles
    pos          (n, 3) centres [m]
    radius       (n,) radii [m] (or a scalar)
    vel          (n, 3) initial velocities [m/s] (optional, default 0)
    density      [kg/m^3]
    young        Young modulus E [Pa]
    poisson      Poisson ratio nu
    restitution  normal coefficient of restitution e (particle-particle and particle-wall)
    friction     Coulomb friction mu (particle-particle and particle-wall)
    box          ((xlo, xhi), (ylo, yhi), (zlo, zhi)) of the planar walls [m]
    open_top     True: no wall at zhi (optional, default False)
    gravity      (3,) [m/s^2]
    dt           time step [s]
    steps        number of steps
    skin         neighbour skin [m]
    thermo_every steps between kinetic-energy samples
    drum         optional dict(axis='x'|'y'|'z', radius=R, omega=w, center=(c1, c2)):
                 a cylinder of radius R about the axis through center (the two other
                 coordinates, in cyclic order: for axis x they are (y, z), for y (z, x), for
                 z (x, y); default: the box centre) spinning at w rad/s (right-handed about
                 +axis); the box extent along the axis gives the two static end plates, the
                 other box extents only size the simulation domain.

Optional scene keys for the contact model (defaults in brackets):

    wall_material       ['rigid'] the walls are rigid (1/E* = (1-nu^2)/E, 1/G* = (2-nu)/G of the
                        particle alone, as hidem's material 0) or 'same' (the walls have the
                        particle's material: E* and G* are half the rigid values; the native
                        convention of both peer codes)
    damping_match       ['exact'] make the normal damping give the restitution e exactly for
                        the Hertz impact (Tsuji form, alpha found by integrating the impact as
                        hidem does) in both codes, or 'native': hand e to each code as is
                        (LIGGGHTS' beta formula and LAMMPS' Tsuji polynomial then differ)
    tangential_damping  [True] tangential dashpot in LIGGGHTS' convention
                        eta_t = eta_n sqrt(kt_tangent / kn_tangent) (both codes); False: none

Public API: find_peers, ensure_peers, peer_version, write_particle_file, read_dump,
run_liggghts, run_lammps, run_peer (its docstring lists the returned keys), lattice_scene,
flow_scene, rayleigh_time, hertz_alpha_from_restitution, damping_inputs, tsuji_alpha_lammps,
baseline_rss_bytes, packing_fraction, contact_stats; hidem's side, measured the same way in
a child process (bench/peers/hidem_run.py): run_hidem, run_code, hidem_python,
hidem_build_info, hidem_baseline_rss_bytes. The benchmark: bench/peers.py. Checks: bench/peers/checks.py, bench/peers/verify.py.
"""

from __future__ import annotations

import functools
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
TEMPLATES = os.path.join(HERE, "peers")

#: executable names tried for each code, first found wins
EXECUTABLES = {
    "liggghts": ("liggghts", "lmp_liggghts"),
    "lammps": ("lmp", "lmp_serial", "lmp_mpi", "lammps"),
}
#: Debian packages that provide them
PACKAGES = {"liggghts": "liggghts", "lammps": "lammps"}

# Young modulus factor that makes a LIGGGHTS wall material practically rigid
RIGID_FACTOR = 1.0e6


# --------------------------------------------------------------------------- executables

def find_peers() -> dict:
    """Return {'liggghts': path or None, 'lammps': path or None}."""
    found = {}
    for code, names in EXECUTABLES.items():
        path = None
        for name in names:
            path = shutil.which(name)
            if path:
                break
        found[code] = path
    return found


def ensure_peers(install: bool = True, quiet: bool = True) -> dict:
    """find_peers(); if some are missing and ``install`` and we are root, apt-get install them.

    Returns the find_peers() dict after the attempt. Prints a message (to stderr) naming
    the command to run when it cannot install.
    """
    found = find_peers()
    missing = [PACKAGES[c] for c, p in found.items() if p is None]
    if not missing:
        return found
    is_root = hasattr(os, "geteuid") and os.geteuid() == 0
    apt = shutil.which("apt-get")
    if not install or not is_root or not apt:
        why = "not root" if not is_root else ("no apt-get" if not apt else "install=False")
        print(f"peers_lib: missing {' '.join(missing)} ({why}); install with: "
              f"apt-get install -y {' '.join(missing)}", file=sys.stderr)
        return found
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    out = subprocess.DEVNULL if quiet else None
    subprocess.run([apt, "update"], env=env, stdout=out, stderr=out, check=False)
    r = subprocess.run([apt, "install", "-y", *missing], env=env, stdout=out, stderr=out,
                       check=False)
    if r.returncode != 0:
        print(f"peers_lib: apt-get install {' '.join(missing)} failed (rc {r.returncode})",
              file=sys.stderr)
    return find_peers()


def _run_env() -> dict:
    env = dict(os.environ)
    env["OMP_NUM_THREADS"] = "1"
    # OpenMPI singleton (Debian's lmp is linked with it): keep it quiet and local
    env.setdefault("OMPI_MCA_btl", "self,vader")
    env.setdefault("OMPI_MCA_rmaps_base_oversubscribe", "1")
    return env


@functools.lru_cache(maxsize=None)
def peer_version(code: str, exe: str | None = None) -> str:
    """The version banner of a peer code, e.g. 'LAMMPS (29 Sep 2021 - Update 2)'."""
    exe = exe or find_peers()[code]
    if not exe:
        return "not installed"
    try:
        r = subprocess.run([exe, "-h"], capture_output=True, text=True, timeout=60,
                           env=_run_env(), cwd=_scratch_dir())
        text = r.stdout + r.stderr
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"unknown ({exc})"
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("LIGGGHTS") or line.startswith("Large-scale") or \
                line.startswith("LAMMPS"):
            if line.startswith("Large-scale"):
                m = re.search(r"- (\d+ \w+ \d+.*)$", line)
                return "LAMMPS (" + (m.group(1) if m else line) + ")"
            return line
    return "unknown"


def _scratch_dir() -> str:
    d = os.path.join(os.environ.get("TMPDIR", "/tmp"), "hidem_peers_scratch")
    os.makedirs(d, exist_ok=True)
    return d


# --------------------------------------------------------------------------- files

def write_particle_file(path, pos, radius, vel=None, density=2500.0, box=None, ntypes=1,
                        types=None, omega=None, margin=None):
    """Write a LAMMPS data file for atom_style sphere (LAMMPS) / granular (LIGGGHTS).

    Atoms lines are ``id type diameter density x y z``; a Velocities section
    ``id vx vy vz wx wy wz`` is written when ``vel`` or ``omega`` is given. ``box`` is the
    simulation domain ((xlo, xhi), (ylo, yhi), (zlo, zhi)); by default the particles'
    bounding box grown by ``margin`` (default: the largest radius). ``ntypes`` atom types are
    declared (LIGGGHTS uses type 2 as the wall material), all atoms get ``types`` (default 1).
    """
    pos = np.asarray(pos, dtype=float).reshape(-1, 3)
    n = len(pos)
    radius = np.broadcast_to(np.asarray(radius, dtype=float), (n,))
    density = np.broadcast_to(np.asarray(density, dtype=float), (n,))
    types = np.ones(n, dtype=int) if types is None else np.broadcast_to(
        np.asarray(types, dtype=int), (n,))
    if box is None:
        m = float(radius.max()) if margin is None else float(margin)
        box = [(float(pos[:, k].min()) - m, float(pos[:, k].max()) + m) for k in range(3)]
    g = "%.17g"
    lines = ["LAMMPS data file for the hidem peer benchmark (bench/peers_lib.py)", "",
             f"{n} atoms", f"{int(ntypes)} atom types", ""]
    for k, (a, b) in zip("xyz", box):
        lines.append(f"{g % a} {g % b} {k}lo {k}hi")
    lines += ["", "Atoms", ""]
    ids = np.arange(1, n + 1)
    atoms = np.column_stack([ids, types, 2.0 * radius, density, pos])
    lines += [("%d %d " + " ".join([g] * 5)) % tuple(row) for row in atoms.tolist()]
    if vel is not None or omega is not None:
        v = np.zeros((n, 3)) if vel is None else np.asarray(vel, dtype=float).reshape(n, 3)
        w = np.zeros((n, 3)) if omega is None else np.asarray(omega, dtype=float).reshape(n, 3)
        lines += ["", "Velocities", ""]
        vel_rows = np.column_stack([ids, v, w])
        lines += [("%d " + " ".join([g] * 6)) % tuple(row) for row in vel_rows.tolist()]
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return path


def read_dump(path) -> dict:
    """Parse the last snapshot of a LAMMPS/LIGGGHTS 'custom' text dump.

    Returns {'step', 'ids', 'columns': {name: array}} with rows sorted by id.
    """
    with open(path) as fh:
        lines = fh.read().splitlines()
    starts = [i for i, l in enumerate(lines) if l.startswith("ITEM: TIMESTEP")]
    if not starts:
        raise ValueError(f"{path}: no snapshot")
    s = starts[-1]
    step = int(lines[s + 1].split()[0])
    natoms = int(lines[s + 3].split()[0])
    hdr = next(i for i in range(s, len(lines)) if lines[i].startswith("ITEM: ATOMS"))
    names = lines[hdr].split()[2:]
    data = np.loadtxt(lines[hdr + 1:hdr + 1 + natoms], ndmin=2)
    cols = {nm: data[:, k] for k, nm in enumerate(names)}
    order = np.argsort(cols["id"])
    cols = {nm: c[order] for nm, c in cols.items()}
    return {"step": step, "ids": cols["id"].astype(int), "columns": cols}


def _parse_log(text: str, steps: int) -> dict:
    """Thermo blocks (step, c_tke, c_rke), loop time of the main run, reported memory."""
    out = {"loop_seconds": None, "thermo": None, "reported_mbytes": None}
    m = None
    for m in re.finditer(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps", text):
        if int(m.group(3)) == steps:
            out["loop_seconds"] = float(m.group(1))
            out["procs"] = int(m.group(2))
            break
    mem = re.search(r"Per MPI rank memory allocation \(min/avg/max\) = ([0-9.eE+-]+) \| "
                    r"([0-9.eE+-]+) \| ([0-9.eE+-]+) Mbytes", text)
    if mem is None:
        mem = re.search(r"Memory usage per processor = ([0-9.eE+-]+) Mbytes", text)
    if mem:
        out["reported_mbytes"] = float(mem.groups()[-1])
    rows = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        head = lines[i].split()
        # LAMMPS heads the columns c_tke c_rke, LIGGGHTS tke rke
        if head[:1] == ["Step"] and ("c_tke" in head or "tke" in head):
            tk, rk = ("c_tke", "c_rke") if "c_tke" in head else ("tke", "rke")
            ks, kt, kr = head.index("Step"), head.index(tk), head.index(rk)
            i += 1
            while i < len(lines):
                parts = lines[i].split()
                try:
                    rows.append((int(parts[ks]), float(parts[kt]), float(parts[kr])))
                except (ValueError, IndexError):
                    break
                i += 1
        i += 1
    if rows:
        arr = np.array(rows, dtype=float)
        # drop repeated steps (the setup line of a later run repeats the last step)
        _, keep = np.unique(arr[:, 0], return_index=True)
        out["thermo"] = arr[np.sort(keep)]
    return out


def _parse_cpu_use(text: str):
    """LAMMPS' '43.5% CPU use with 1 MPI tasks' of the main run as a fraction (None if the
    code does not print it; LIGGGHTS 3.8 does not)."""
    m = re.findall(r"([0-9.]+)% CPU use with", text)
    return float(m[-1]) / 100.0 if m else None


def _render(template_name: str, values: dict) -> str:
    with open(os.path.join(TEMPLATES, template_name)) as fh:
        text = fh.read()

    def sub(m):
        key = m.group(1)
        if key not in values:
            raise KeyError(f"{template_name}: no value for {{{{{key}}}}}")
        return str(values[key])

    return re.sub(r"\{\{(\w+)\}\}", sub, text)


def _num(x) -> str:
    return repr(float(x))


# --------------------------------------------------------------------------- physics helpers

def rayleigh_time(radius, density, young, poisson) -> float:
    """Rayleigh wave time pi R sqrt(rho/G) / (0.1631 nu + 0.8766) of the smallest particle."""
    g = young / (2.0 * (1.0 + poisson))
    r = float(np.min(radius))
    return math.pi * r * math.sqrt(density / g) / (0.1631 * poisson + 0.8766)


def _restitution_of_alpha(alphas, h=2.0e-4, tmax=20.0):
    """Restitution of x'' = -x^1.5 - alpha x^0.25 x', x(0) = 0, x'(0) = 1, for each alpha
    (vectorised RK4; velocity linearly interpolated where x comes back to 0)."""
    a = np.asarray(alphas, dtype=float)
    x = np.zeros_like(a)
    v = np.ones_like(a)
    e = np.full_like(a, np.nan)
    live = np.ones(a.shape, dtype=bool)

    def acc(xx, vv):
        xp = np.maximum(xx, 0.0)
        return -xp * np.sqrt(xp) - a * np.sqrt(np.sqrt(xp)) * vv

    t = 0.0
    while t < tmax and live.any():
        k1x, k1v = v, acc(x, v)
        k2x = v + 0.5 * h * k1v
        k2v = acc(x + 0.5 * h * k1x, k2x)
        k3x = v + 0.5 * h * k2v
        k3v = acc(x + 0.5 * h * k2x, k3x)
        k4x = v + h * k3v
        k4v = acc(x + h * k3x, k4x)
        xn = x + h / 6.0 * (k1x + 2 * k2x + 2 * k3x + k4x)
        vn = v + h / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        t += h
        back = live & (xn <= 0.0) & (t > h)
        if back.any():
            s = x[back] / (x[back] - xn[back])
            e[back] = -(v[back] + s * (vn[back] - v[back]))
            live &= ~back
        x, v = xn, vn
    e[live] = 0.0  # never came back (over-damped)
    return e


@functools.lru_cache(maxsize=64)
def hertz_alpha_from_restitution(e: float) -> float:
    """alpha of the Tsuji-form damping F_d = alpha sqrt(m* k) d^(1/4) v_n (k = 4/3 E* sqrt(R*))
    that gives the restitution e exactly for a Hertz impact (independent of impact speed)."""
    e = float(e)
    if e >= 1.0:
        return 0.0
    # start from the closed form sqrt(5) |beta(e)| (LIGGGHTS' formula), which the integration
    # reproduces to ~1e-6 for 0.1 <= e <= 0.99, and refine around it
    b = abs(math.log(e)) / math.sqrt(math.log(e) ** 2 + math.pi ** 2) if e > 0 else 1.0
    guess = math.sqrt(5.0) * b
    lo, hi = 0.99 * guess, 1.01 * guess
    for _ in range(3):  # bracket shrinks 1/16 per round
        grid = np.linspace(lo, hi, 17)
        ee = _restitution_of_alpha(grid)
        if not ee[0] >= e >= ee[-1]:  # outside the bracket: widen it
            lo, hi = (0.0, lo) if e > ee[0] else (hi, 4.0 * hi)
            continue
        k = int(np.searchsorted(-ee, -e))  # ee decreases with alpha
        k = min(max(k, 1), len(grid) - 1)
        lo, hi = grid[k - 1], grid[k]
    # final linear interpolation inside the bracket
    elo, ehi = _restitution_of_alpha([lo, hi])
    return float(lo + (hi - lo) * (elo - e) / (elo - ehi))


def tsuji_alpha_lammps(e):
    """LAMMPS' 'damping tsuji' conversion of the given restitution to alpha (Tsuji 1992 fit)."""
    return (1.2728 - 4.2783 * e + 11.087 * e ** 2 - 22.348 * e ** 3 + 27.467 * e ** 4
            - 18.022 * e ** 5 + 4.8218 * e ** 6)


def _invert_decreasing(f, target, lo=0.0, hi=1.0):
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if f(mid) > target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def damping_inputs(e: float, match: str = "exact") -> dict:
    """Restitution values to hand LIGGGHTS and LAMMPS, and the alpha each then applies.

    All three forms are F_d = alpha sqrt(m* * 4/3 E* a) v_n (a = sqrt(R* d)):
      LIGGGHTS: alpha = sqrt(5) |beta(e_lig)|, beta = ln e / sqrt(ln^2 e + pi^2)
      LAMMPS tsuji: alpha = polynomial(e_lmp)
      exact: alpha with which a Hertz impact rebounds with e (hidem's choice)
    """
    e = float(e)
    if match == "native":
        e_lig = e_lmp = e
    elif match == "exact":
        alpha = hertz_alpha_from_restitution(e)
        b = alpha / math.sqrt(5.0)
        if b >= 1.0:
            raise ValueError(f"restitution {e} too low for LIGGGHTS' beta formula")
        e_lig = math.exp(-math.pi * b / math.sqrt(1.0 - b * b)) if b > 0 else 1.0
        e_lmp = _invert_decreasing(tsuji_alpha_lammps, alpha) if alpha > 0 else 1.0
    else:
        raise ValueError(f"damping_match must be 'exact' or 'native', not {match!r}")

    def beta(x):
        return math.log(x) / math.sqrt(math.log(x) ** 2 + math.pi ** 2) if x < 1 else 0.0

    return {"e": e, "match": match, "e_liggghts": e_lig, "e_lammps": e_lmp,
            "alpha_exact": hertz_alpha_from_restitution(e),
            "alpha_liggghts": math.sqrt(5.0) * abs(beta(e_lig)),
            "alpha_lammps": tsuji_alpha_lammps(e_lmp)}


def _volume_below(z, r, zc):
    """Volume of spheres (centre height z, radius r) below the plane at height zc."""
    h = np.clip(zc - (z - r), 0.0, 2.0 * r)
    return np.pi * h * h * (3.0 * r - h) / 3.0


def packing_fraction(pos, radius, box, z_top=None, z_range=None):
    """Solid fraction of a bed in the planar box.

    Default: particle volume / (floor area * bed height), the bed height ``z_top`` or, if not
    given, the mean of the highest 5 % of (z + r). With ``z_range=(z1, z2)``: the exact solid
    fraction of that horizontal slab (sphere caps cut at both planes), e.g. a slab a few
    diameters above the floor and below the surface to leave out the boundary layers.
    """
    pos = np.asarray(pos, dtype=float)
    r = np.broadcast_to(np.asarray(radius, dtype=float), (len(pos),))
    (xlo, xhi), (ylo, yhi), (zlo, _) = box
    area = (xhi - xlo) * (yhi - ylo)
    z = pos[:, 2]
    if z_range is not None:
        z1, z2 = map(float, z_range)
        vol = _volume_below(z, r, z2) - _volume_below(z, r, z1)
        return float(vol.sum() / (area * (z2 - z1)))
    if z_top is None:
        k = max(1, int(0.05 * len(pos)))
        z_top = float(np.mean(np.sort(z + r)[-k:]))
    vol = _volume_below(z, r, z_top)
    return float(vol.sum() / (area * (z_top - zlo)))


def lattice_scene(n=2000, radius=1.0e-3, spacing=2.2, jitter=0.1, box_side=None,
                  density=2500.0, young=1.0e7, poisson=0.25, restitution=0.5, friction=0.5,
                  gravity=(0.0, 0.0, -9.81), dt_rayleigh=0.2, steps=2000, skin=None,
                  thermo_every=None, seed=1, open_top=False, drum=None):
    """The verification scene: n spheres on a jittered cubic lattice (spacing * r, jitter a
    fraction of the free gap, so no overlaps) filling a square box from the floor up.

    box_side defaults to 20 diameters; the box is a cube of that side, or taller when the
    lattice needs it (its top layer plus one spacing). dt = dt_rayleigh * Rayleigh time; skin defaults to 0.1 diameter.
    """
    rng = np.random.default_rng(seed)
    d = 2.0 * radius
    side = 20.0 * d if box_side is None else float(box_side)
    a = spacing * radius
    per = int(math.floor((side - d) / a)) + 1  # lattice points per row
    layers = int(math.ceil(n / per ** 2))
    idx = np.arange(n)
    ix, iy, iz = idx % per, (idx // per) % per, idx // per ** 2
    gap = a - d
    off = (side - (per - 1) * a) / 2.0
    pos = np.stack([off + ix * a, off + iy * a, radius + 0.5 * gap + iz * a], axis=1)
    pos += rng.uniform(-0.5, 0.5, size=pos.shape) * jitter * gap
    height = max(side, radius + 0.5 * gap + (layers - 1) * a + radius + 0.5 * gap + a)
    box = ((0.0, side), (0.0, side), (0.0, height))
    dt = dt_rayleigh * rayleigh_time(radius, density, young, poisson)
    return {"n": n, "pos": pos, "radius": np.full(n, radius), "vel": np.zeros((n, 3)),
            "density": density, "young": young, "poisson": poisson,
            "restitution": restitution, "friction": friction, "box": box,
            "open_top": open_top, "gravity": np.asarray(gravity, dtype=float), "dt": dt,
            "steps": int(steps), "skin": 0.1 * d if skin is None else skin,
            "thermo_every": max(1, steps // 100) if thermo_every is None else thermo_every,
            **({"drum": drum} if drum else {})}


# --------------------------------------------------------------------------- scene set-up

_PERM = {"z": (0, 1, 2), "x": (1, 2, 0), "y": (2, 0, 1)}  # new axis k = old axis perm[k]


def _prepare(scene: dict):
    """Validated copy of the scene in the frame the templates use (drum axis = z through the
    origin). Returns (scene_in_frame, to_frame, from_frame) with the two maps on (m, 3)."""
    sc = dict(scene)
    pos = np.asarray(sc["pos"], dtype=float).reshape(-1, 3)
    n = int(sc.get("n", len(pos)))
    if len(pos) != n:
        raise ValueError(f"scene n = {n} but pos has {len(pos)} rows")
    radius = np.broadcast_to(np.asarray(sc["radius"], dtype=float), (n,)).copy()
    vel = np.zeros((n, 3)) if sc.get("vel") is None else \
        np.asarray(sc["vel"], dtype=float).reshape(n, 3)
    box = np.asarray(sc["box"], dtype=float).reshape(3, 2)
    grav = np.asarray(sc.get("gravity", (0.0, 0.0, 0.0)), dtype=float)
    drum = sc.get("drum")
    if drum:
        axis = drum.get("axis", "z")
        perm = list(_PERM[axis])
        others = perm[:2]
        center = drum.get("center")
        if center is None:
            center = [box[k].mean() for k in others]
        shift = np.zeros(3)
        shift[others[0]], shift[others[1]] = center
    else:
        perm, shift = [0, 1, 2], np.zeros(3)
    inv = np.argsort(perm)

    def to_frame(a, translate=True):
        a = np.asarray(a, dtype=float)
        return (a - shift)[..., perm] if translate else a[..., perm]

    def from_frame(a, translate=True):
        a = np.asarray(a, dtype=float)[..., inv]
        return a + shift if translate else a

    sc.update(n=n, pos=to_frame(pos), radius=radius, vel=to_frame(vel, False),
              gravity=to_frame(grav, False),
              box=(box - shift[:, None])[perm])
    sc["_shift"], sc["_perm"] = shift, perm
    return sc, to_frame, from_frame


def _material_values(sc: dict) -> dict:
    E, nu = float(sc["young"]), float(sc["poisson"])
    G = E / (2.0 * (1.0 + nu))
    wall = sc.get("wall_material", "rigid")
    if wall not in ("rigid", "same"):
        raise ValueError("wall_material must be 'rigid' or 'same'")
    estar_pp = E / (2.0 * (1.0 - nu * nu))
    gstar_pp = G / (2.0 * (2.0 - nu))
    fac = 2.0 if wall == "rigid" else 1.0
    td = sc.get("tangential_damping", True)
    # tangential/normal damping ratio of LIGGGHTS: sqrt(8 G* / (2 E*)), same for pp and pw
    xg = math.sqrt(4.0 * gstar_pp / estar_pp) if td else 0.0
    return {"E": E, "nu": nu, "G": G, "wall": wall, "estar_pp": estar_pp,
            "gstar_pp": gstar_pp, "estar_pw": fac * estar_pp, "gstar_pw": fac * gstar_pp,
            "xgammat": xg, "tangential_damping": bool(td)}


def _domain(sc: dict):
    """Simulation box for the data file: walls (or the drum) grown by a margin."""
    r = float(np.max(sc["radius"]))
    pos = sc["pos"]
    box = np.array(sc["box"], dtype=float)
    if sc.get("drum"):
        R = float(sc["drum"]["radius"])
        box[0] = (-R, R)
        box[1] = (-R, R)
    lo = np.minimum(box[:, 0], pos.min(axis=0) - r)
    hi = np.maximum(box[:, 1], pos.max(axis=0) + r)
    m = 2.0 * r + float(sc["skin"])
    return [(lo[k] - m, hi[k] + m) for k in range(3)]


def _common_values(sc: dict, data_file: str, dump_file: str) -> dict:
    g = np.asarray(sc["gravity"], dtype=float)
    gmag = float(np.linalg.norm(g))
    gdir = g / gmag if gmag > 0 else np.array([0.0, 0.0, -1.0])
    box = sc["box"]
    v = {"data_file": data_file, "dump_file": dump_file, "skin": _num(sc["skin"]),
         "dt": _num(sc["dt"]), "steps": int(sc["steps"]),
         "thermo_every": int(sc.get("thermo_every", max(1, int(sc["steps"]) // 100))),
         "g_mag": _num(gmag), "g_dir": " ".join(_num(c) for c in gdir),
         "xlo": _num(box[0][0]), "xhi": _num(box[0][1]), "ylo": _num(box[1][0]),
         "yhi": _num(box[1][1]), "zlo": _num(box[2][0]), "zhi": _num(box[2][1]),
         "friction": _num(sc["friction"]), "poisson": _num(sc["poisson"])}
    if sc.get("drum"):
        d = sc["drum"]
        R = float(d["radius"])
        v.update(drum_radius=_num(R), drum_cx=_num(0.0), drum_cy=_num(0.0),
                 omega=_num(float(d.get("omega", 0.0))),
                 # LIGGGHTS: 'shear x w' spins a zcylinder at w rad/s, but takes the wall
                 # velocity at the particle centre, w (R - r), not at the contact point, w R:
                 # scale w by R / (R - r) so the drum surface moves at omega R (exact for one
                 # radius; the mean radius is used)
                 vshear=_num(float(d.get("omega", 0.0)) * R
                             / (R - float(np.mean(sc["radius"])))))
    return v


# --------------------------------------------------------------------------- running

_WRAPPER = r"""
import os, re, resource, subprocess, sys, time
tick = os.sysconf("SC_CLK_TCK")
def cpu_of(pid):
    try:
        with open("/proc/%d/stat" % pid) as fh:
            f = fh.read()
        f = f[f.rindex(")") + 2:].split()
        return (int(f[11]) + int(f[12])) / tick
    except (OSError, ValueError, IndexError):
        return -1.0
t0 = time.perf_counter()
screen = open("screen.txt", "wb")
p = subprocess.Popen(sys.argv[2:], stdout=screen, stderr=subprocess.STDOUT)
marks = {"start": None, "end": None}
buf, pos = "", 0
start_re = re.compile(r"^\s*Step\s.*\n\s*\d+\s", re.M)
end_re = re.compile(r"Loop time of")
while p.poll() is None:
    time.sleep(0.1)
    try:
        with open("screen.txt", "rb") as fh:
            fh.seek(pos)
            new = fh.read().decode("utf-8", "replace")
    except OSError:
        new = ""
    pos += len(new.encode("utf-8"))
    buf = (buf + new)[-4000:]
    if marks["start"] is None and start_re.search(buf):
        marks["start"] = (time.perf_counter() - t0, cpu_of(p.pid))
    if marks["start"] is not None and marks["end"] is None and end_re.search(buf):
        marks["end"] = (time.perf_counter() - t0, cpu_of(p.pid))
rc = p.returncode
t = time.perf_counter() - t0
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
s0 = marks["start"] or (-1.0, -1.0)
s1 = marks["end"] or (-1.0, -1.0)
open(sys.argv[1], "w").write("%d %r %d %r %r %r %r %r\n" % (rc, t, ru.ru_maxrss,
                             ru.ru_utime + ru.ru_stime, s0[0], s0[1], s1[0], s1[1]))
"""


def _run_measured(cmd, cwd, timeout=None, env=None):
    """Run cmd in cwd with one thread; return (rc, wall seconds, peak RSS bytes).

    Peak RSS is the child's ru_maxrss, taken in a fresh Python wrapper process so that
    earlier children of this process do not count. The wrapper also polls (every 0.1 s) the
    child's screen output for the first thermo row of the run (after set-up) and for
    'Loop time of', and reads the child's CPU time (/proc/PID/stat) at each: the CPU time
    of the loop, to +-0.1 s (0 when the loop is shorter than the poll). The child's CPU
    time in all (user + system) and that of the loop (None when the markers were not
    seen) are kept in ``_LAST_CPU``."""
    stats = os.path.join(cwd, "run_stats.txt")
    if os.path.exists(stats):
        os.remove(stats)
    proc = subprocess.Popen([sys.executable, "-c", _WRAPPER, stats, *cmd], cwd=cwd,
                            env=_run_env() if env is None else env, start_new_session=True)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)  # the wrapper and the code under it (own session)
        proc.wait()
        raise
    f = open(stats).read().split()
    rc, wall, maxrss_kb, cpu = int(f[0]), float(f[1]), int(f[2]), float(f[3])
    w0, c0, w1, c1 = (float(x) for x in f[4:8])
    loop_cpu = c1 - c0 if min(c0, c1) >= 0 else None
    loop_wall = w1 - w0 if min(w0, w1) >= 0 else None
    _LAST_CPU.clear()
    _LAST_CPU.update(process=cpu, loop=loop_cpu, loop_wall_polled=loop_wall)
    return rc, wall, maxrss_kb * 1024


_LAST_CPU: dict = {}



@functools.lru_cache(maxsize=None)
def baseline_rss_bytes(code: str, exe: str) -> int:
    """Peak RSS of the executable doing nothing (loads its libraries, reads 'units si')."""
    d = os.path.join(_scratch_dir(), f"baseline_{code}")
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, "in.base"), "w") as fh:
        fh.write("units si\n")
    _, _, rss = _run_measured([exe, "-in", "in.base", "-log", "log.base"], d)
    return rss


def _finish(code, exe, sc, from_frame, workdir, log_file, dump_file, rc, wall, rss, extra):
    cpu = dict(_LAST_CPU)  # of the run just made (baseline_rss_bytes below runs another)
    text = open(os.path.join(workdir, log_file)).read() if os.path.exists(
        os.path.join(workdir, log_file)) else ""
    if rc != 0 or re.search(r"^ERROR", text, re.M):
        screen = os.path.join(workdir, "screen.txt")
        tail = open(screen).read()[-3000:] if os.path.exists(screen) else text[-3000:]
        raise RuntimeError(f"{code} failed (rc {rc}) in {workdir}:\n{tail}")
    steps = int(sc["steps"])
    parsed = _parse_log(text, steps)
    if parsed["loop_seconds"] is None:
        raise RuntimeError(f"{code}: no 'Loop time ... for {steps} steps' in {log_file}")
    secs = parsed["loop_seconds"]
    n = int(sc["n"])
    dump = read_dump(os.path.join(workdir, dump_file))
    c = dump["columns"]
    if len(dump["ids"]) != n:
        raise RuntimeError(f"{code}: final dump has {len(dump['ids'])} particles, not {n}")
    pos = from_frame(np.stack([c["x"], c["y"], c["z"]], axis=1))
    vel = from_frame(np.stack([c["vx"], c["vy"], c["vz"]], axis=1), translate=False)
    th = parsed["thermo"]
    ke = {"step": th[:, 0].astype(int), "time": th[:, 0] * float(sc["dt"]),
          "ke_trans": th[:, 1], "ke_rot": th[:, 2], "ke": th[:, 1] + th[:, 2]}
    base = baseline_rss_bytes(code, exe)
    res = {"code": code, "version": peer_version(code, exe), "executable": exe,
           "n": n, "steps": steps, "dt": float(sc["dt"]), "seconds": secs,
           "cundall_number": n * steps / secs if secs > 0 else float("inf"),
           "peak_rss_bytes": rss, "bytes_per_particle": rss / n,
           "baseline_rss_bytes": base,
           "bytes_per_particle_net": (rss - base) / n,
           "reported_mbytes": parsed["reported_mbytes"],
           "process_seconds": wall, "process_cpu_seconds": cpu.get("process"),
           "loop_cpu_seconds": cpu.get("loop"),
           "cpu_use": _parse_cpu_use(text),
           "ke_history": ke, "final_ids": dump["ids"], "final_positions": pos,
           "final_velocities": vel, "workdir": os.path.abspath(workdir),
           "log": os.path.join(os.path.abspath(workdir), log_file)}
    res.update(extra)
    return res


def _unbuffered():
    """Prefix that line-buffers the code's stdout: LIGGGHTS/LAMMPS call MPI_Abort on an
    ERROR, which loses block-buffered output (the log file too), so the message would vanish."""
    sb = shutil.which("stdbuf")
    return [sb, "-oL", "-eL"] if sb else []


def _workdir(workdir):
    os.makedirs(workdir, exist_ok=True)
    return workdir


def run_liggghts(scene: dict, workdir, exe: str | None = None, timeout: float | None = None):
    """Run the scene in LIGGGHTS (serial, one thread) in ``workdir``; see run_peer()."""
    exe = exe or find_peers()["liggghts"]
    if not exe:
        raise FileNotFoundError("LIGGGHTS not found (peers_lib.ensure_peers() installs it)")
    workdir = _workdir(workdir)
    sc, _, from_frame = _prepare(scene)
    mat = _material_values(sc)
    damp = damping_inputs(float(sc["restitution"]), sc.get("damping_match", "exact"))
    E, nu = mat["E"], mat["nu"]
    rigid = mat["wall"] == "rigid"
    ntypes = 2 if rigid else 1
    wall_type = 2 if rigid else 1
    e_l, mu = damp["e_liggghts"], float(sc["friction"])
    write_particle_file(os.path.join(workdir, "particles.data"), sc["pos"], sc["radius"],
                        vel=sc["vel"], density=float(sc["density"]), box=_domain(sc),
                        ntypes=ntypes)
    v = _common_values(sc, "particles.data", "final.dump")
    v.update(ntypes=ntypes, wall_type=wall_type,
             young_list=" ".join(_num(x) for x in ([E, RIGID_FACTOR * E] if rigid else [E])),
             poisson_list=" ".join(_num(nu) for _ in range(ntypes)),
             restitution_matrix=" ".join(_num(e_l) for _ in range(ntypes ** 2)),
             friction_matrix=" ".join(_num(mu) for _ in range(ntypes ** 2)),
             tangential_damping="" if mat["tangential_damping"] else "tangential_damping off",
             top_comment="# open top: " if sc.get("open_top") else "",
             wall_note=("rigid: Young modulus %g x the particles'" % RIGID_FACTOR) if rigid
             else "same material as the particles",
             restitution_note=f"damping_match {damp['match']}: target e = {damp['e']:.6g}")
    tmpl = "liggghts_drum.in" if sc.get("drum") else "liggghts_box.in"
    with open(os.path.join(workdir, "in.liggghts"), "w") as fh:
        fh.write(_render(tmpl, v))
    cmd = _unbuffered() + [exe, "-in", "in.liggghts", "-log", "log.liggghts", "-echo", "none"]
    rc, wall, rss = _run_measured(cmd, workdir, timeout)
    return _finish("liggghts", exe, sc, from_frame, workdir, "log.liggghts", "final.dump",
                   rc, wall, rss, {"input": os.path.join(workdir, "in.liggghts"),
                                   "command": " ".join(cmd), "damping": damp,
                                   "material": mat})


def run_lammps(scene: dict, workdir, exe: str | None = None, timeout: float | None = None):
    """Run the scene in LAMMPS (serial, one thread) in ``workdir``; see run_peer()."""
    exe = exe or find_peers()["lammps"]
    if not exe:
        raise FileNotFoundError("LAMMPS not found (peers_lib.ensure_peers() installs it)")
    workdir = _workdir(workdir)
    sc, _, from_frame = _prepare(scene)
    mat = _material_values(sc)
    damp = damping_inputs(float(sc["restitution"]), sc.get("damping_match", "exact"))
    E, nu = mat["E"], mat["nu"]
    write_particle_file(os.path.join(workdir, "particles.data"), sc["pos"], sc["radius"],
                        vel=sc["vel"], density=float(sc["density"]), box=_domain(sc),
                        ntypes=1)
    v = _common_values(sc, "particles.data", "final.dump")
    # fix wall/gran granular hertz/material takes one E, nu. LAMMPS 29Sep2021 forms the wall's
    # E* = E / (2 (1 - nu)) from them (not E / (2 (1 - nu^2)) as for two particles; measured:
    # a resting sphere's overlap gives E* 1 + nu times too stiff), so hand it
    # E_in = 2 (1 - nu) E*_target: E*_target = E / (1 - nu^2) (rigid) or E / (2 (1 - nu^2)).
    wall_young = 2.0 * (1.0 - nu) * mat["estar_pw"]
    v.update(young=_num(E), damp=_num(damp["e_lammps"]), kt=_num(8.0 * mat["gstar_pp"]),
             wall_young=_num(wall_young), wall_kt=_num(8.0 * mat["gstar_pw"]),
             xgammat=_num(mat["xgammat"]),
             zhi_or_null="NULL" if sc.get("open_top") else _num(sc["box"][2][1]),
             wall_note=("rigid wall: E*_w = E/(1-nu^2), kt_w = 8 G/(2-nu); E given as "
                        "2(1-nu) E*_w as LAMMPS forms E*_w = E/(2(1-nu))" if mat["wall"] == "rigid"
                        else "walls of the particle material: E given as (1-nu) E/(1-nu^2)"),
             restitution_note=f"damping_match {damp['match']}: target e = {damp['e']:.6g}")
    tmpl = "lammps_drum.in" if sc.get("drum") else "lammps_box.in"
    with open(os.path.join(workdir, "in.lammps"), "w") as fh:
        fh.write(_render(tmpl, v))
    cmd = _unbuffered() + [exe, "-in", "in.lammps", "-log", "log.lammps", "-echo", "none", "-nocite"]
    rc, wall, rss = _run_measured(cmd, workdir, timeout)
    return _finish("lammps", exe, sc, from_frame, workdir, "log.lammps", "final.dump",
                   rc, wall, rss, {"input": os.path.join(workdir, "in.lammps"),
                                   "command": " ".join(cmd), "damping": damp,
                                   "material": mat})


def run_peer(code: str, scene: dict, workdir, **kw) -> dict:
    """Run ``scene`` in ``code`` ('liggghts' or 'lammps'). Returns a dict with

    code, version, executable, n, steps, dt,
    seconds            the code's own 'Loop time' of the run (setup and output excluded)
    cundall_number     n * steps / seconds
    peak_rss_bytes     peak resident memory of the process (ru_maxrss)
    bytes_per_particle peak_rss_bytes / n
    baseline_rss_bytes, bytes_per_particle_net  (same, less the idle executable's RSS)
    reported_mbytes    the code's own 'Per MPI rank memory' estimate
    process_seconds    wall time of the whole process (start-up, setup, output)
    ke_history         dict of arrays step, time [s], ke_trans, ke_rot, ke [J]
    final_ids, final_positions (n, 3), final_velocities (n, 3)  sorted by id, scene frame
    workdir, log, input, command, damping, material
    """
    fn = {"liggghts": run_liggghts, "lammps": run_lammps}[code]
    return fn(scene, workdir, **kw)


# --------------------------------------------------------------------------- hidem

HIDEM_CHILD = os.path.join(TEMPLATES, "hidem_run.py")


def _repo_root() -> str:
    return os.path.dirname(HERE)


def hidem_python() -> str:
    """The Python that has hidem installed: $HIDEM_PYTHON, else the repository's .venv, else
    this interpreter."""
    env = os.environ.get("HIDEM_PYTHON")
    if env:
        return env
    venv = os.path.join(_repo_root(), ".venv", "bin", "python")
    return venv if os.path.exists(venv) else sys.executable


@functools.lru_cache(maxsize=None)
def hidem_build_info(python: str | None = None) -> dict:
    """Which hidem build runs: the repository's commit, whether the core's sources differ from
    it (another developer may be editing them), and the installed extension's path and mtime."""
    python = python or hidem_python()
    root = _repo_root()
    info = {"python": python}

    def git(*args):
        try:
            return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True,
                                  timeout=30).stdout.rstrip("\n")
        except (OSError, subprocess.TimeoutExpired):
            return ""

    info["commit"] = git("rev-parse", "HEAD")
    info["commit_date"] = git("log", "-1", "--format=%ci")
    dirty = git("status", "--porcelain", "--", "fortran", "hidem", "meson.build",
                "meson.options")
    info["core_sources_modified"] = [l[3:] for l in dirty.splitlines() if l.strip()]
    code = ("import hidem, hidem._core as c, os, json; print(json.dumps({'file': c.__file__, "
            "'mtime': os.path.getmtime(c.__file__), 'version': getattr(hidem, '__version__', '')}))")
    try:
        r = subprocess.run([python, "-c", code], capture_output=True, text=True, timeout=120,
                           cwd=_scratch_dir(), env=_run_env())
        info.update(json.loads(r.stdout.strip().splitlines()[-1]))
        info["core_built"] = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(info["mtime"]))
    except (OSError, subprocess.TimeoutExpired, ValueError, IndexError) as exc:
        info["error"] = f"cannot import hidem with {python}: {exc}"
    return info


@functools.lru_cache(maxsize=None)
def hidem_baseline_rss_bytes(python: str) -> int:
    """Peak RSS of the hidem child doing nothing (Python, numpy and hidem imported, one empty
    Simulation): the counterpart of baseline_rss_bytes for the peers."""
    d = os.path.join(_scratch_dir(), "baseline_hidem")
    os.makedirs(d, exist_ok=True)
    rc, _, rss = _run_measured([python, HIDEM_CHILD, "--baseline", "out.json"], d)
    if rc != 0:
        raise RuntimeError(f"hidem baseline failed (rc {rc}): {open(os.path.join(d, 'screen.txt')).read()[-2000:]}")
    return rss


def run_hidem(scene: dict, workdir, python: str | None = None,
              timeout: float | None = None) -> dict:
    """Run the scene in hidem in a separate process (bench/peers/hidem_run.py, one thread),
    measured like the peers: peak RSS = the process's ru_maxrss, seconds = the stepping only
    (``Simulation.run``'s wall clock; the set-up and the first force phase excluded), KE
    sampled every ``thermo_every`` steps. Returns the keys of run_peer(); walls must be the
    planar box (no drum), rigid (``wall_material='rigid'``) with the exact restitution
    damping and tangential damping (hidem's only Hertz-Mindlin variant)."""
    python = python or hidem_python()
    if scene.get("drum"):
        raise ValueError("run_hidem: drum scenes are not mapped (use the planar box)")
    if scene.get("wall_material", "rigid") != "rigid":
        raise ValueError("run_hidem: only rigid walls (hidem's material 0)")
    if scene.get("damping_match", "exact") != "exact" or not scene.get("tangential_damping", True):
        raise ValueError("run_hidem: hidem has damping_match='exact' with tangential damping only")
    workdir = _workdir(workdir)
    sc, _, _ = _prepare(scene)
    n = int(sc["n"])
    steps = int(sc["steps"])
    every = int(sc.get("thermo_every", max(1, steps // 100)))
    scene_file = os.path.join(workdir, "scene.npz")
    np.savez(scene_file, pos=sc["pos"], radius=sc["radius"], vel=sc["vel"],
             density=float(sc["density"]), young=float(sc["young"]),
             poisson=float(sc["poisson"]), restitution=float(sc["restitution"]),
             friction=float(sc["friction"]), box=np.asarray(sc["box"], dtype=float),
             open_top=bool(sc.get("open_top", False)),
             gravity=np.asarray(sc["gravity"], dtype=float), dt=float(sc["dt"]),
             skin=float(sc["skin"]), steps=steps, thermo_every=every,
             initial_overlap=float(sc.get("initial_overlap", 0.2)),
             check_dt=bool(sc.get("check_dt", True)))
    out_json = os.path.join(workdir, "hidem_out.json")
    if os.path.exists(out_json):
        os.remove(out_json)
    cmd = [python, HIDEM_CHILD, "scene.npz", "hidem_out.json", "final.npz"]
    rc, wall, rss = _run_measured(cmd, workdir, timeout)
    cpu_proc = _LAST_CPU.get("process")
    if rc != 0 or not os.path.exists(out_json):
        tail = open(os.path.join(workdir, "screen.txt")).read()[-3000:]
        raise RuntimeError(f"hidem failed (rc {rc}) in {workdir}:\n{tail}")
    with open(out_json) as fh:
        out = json.load(fh)
    with np.load(os.path.join(workdir, "final.npz")) as z:
        pos, vel = np.array(z["positions"]), np.array(z["velocities"])
    th = np.array(out["thermo"], dtype=float)
    _, keep = np.unique(th[:, 0], return_index=True)
    th = th[np.sort(keep)]
    ke = {"step": th[:, 0].astype(int), "time": th[:, 0] * float(sc["dt"]),
          "ke_trans": th[:, 1], "ke_rot": th[:, 2], "ke": th[:, 1] + th[:, 2]}
    base = hidem_baseline_rss_bytes(python)
    secs = float(out["seconds"])
    info = hidem_build_info(python)
    commit = info.get("commit", "")[:10]
    mod = " + uncommitted core changes" if info.get("core_sources_modified") else ""
    return {"code": "hidem", "version": f"hidem {commit}{mod} (core built {info.get('core_built')})",
            "executable": python + " " + HIDEM_CHILD, "n": n, "steps": int(out["steps"]),
            "dt": float(sc["dt"]), "seconds": secs,
            "cundall_number": n * steps / secs if secs > 0 else float("inf"),
            "peak_rss_bytes": rss, "bytes_per_particle": rss / n,
            "baseline_rss_bytes": base, "bytes_per_particle_net": (rss - base) / n,
            "reported_mbytes": sum(out["memory"][k] for k in
                                   ("particles", "card_pool", "chain_heads", "division",
                                    "cells_peak")) / 2 ** 20,
            "process_seconds": wall, "process_cpu_seconds": cpu_proc,
            "loop_cpu_seconds": float(out["cpu_seconds"]),
            "cpu_use": out["cpu_seconds"] / secs if secs > 0 else None,
            "ke_history": ke, "final_ids": np.arange(1, n + 1), "final_positions": pos,
            "final_velocities": vel, "workdir": os.path.abspath(workdir),
            "log": out_json, "input": scene_file, "command": " ".join(cmd),
            "hidem": {k: out[k] for k in ("counts_start", "counts", "memory", "energy_closure",
                                          "build_seconds", "prepare_seconds", "dt", "skin",
                                          "critical_dt", "check_dt")},
            "build": info,
            "core_built_this_run": time.strftime("%Y-%m-%d %H:%M:%S",
                                                 time.localtime(out["core_mtime"]))}


def run_code(code: str, scene: dict, workdir, **kw) -> dict:
    """run_hidem / run_liggghts / run_lammps by name."""
    if code == "hidem":
        return run_hidem(scene, workdir, **kw)
    return run_peer(code, scene, workdir, **kw)


# --------------------------------------------------------------------------- analysis

def contact_stats(pos, radius, box=None) -> dict:
    """Touching contacts of a packing (pure numpy cell list): pairs with |xi - xj| < ri + rj
    and spheres crossing the planes of ``box`` ((xlo, xhi), (ylo, yhi), (zlo, zhi); None: no
    walls). Returns n, pair_contacts, wall_contacts, contacts_per_particle (2 pairs + walls)
    / n as hidem's counts, mean and max pair overlap over the mean radius, mean wall overlap,
    rattlers (spheres with no contact)."""
    pos = np.ascontiguousarray(pos, dtype=float).reshape(-1, 3)
    n = len(pos)
    r = np.broadcast_to(np.asarray(radius, dtype=float), (n,))
    cell = 2.0 * float(r.max()) * (1.0 + 1e-9)
    lo = pos.min(axis=0)
    q = np.floor((pos - lo) / cell).astype(np.int64)
    dims = q.max(axis=0) + 1
    key = (q[:, 0] * dims[1] + q[:, 1]) * dims[2] + q[:, 2]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    overl = []
    pi_all = []
    pj_all = []
    offsets = [(0, 0, 0)] + [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
                             if (a, b, c) > (0, 0, 0)]
    for off in offsets:
        qq = q + np.array(off)
        ok = np.all((qq >= 0) & (qq < dims), axis=1)
        idx = np.nonzero(ok)[0]
        tk = (qq[idx, 0] * dims[1] + qq[idx, 1]) * dims[2] + qq[idx, 2]
        s = np.searchsorted(ks, tk, "left")
        e = np.searchsorted(ks, tk, "right")
        cnt = e - s
        if cnt.sum() == 0:
            continue
        i = np.repeat(idx, cnt)
        first = np.repeat(s - np.cumsum(cnt) + cnt, cnt)
        j = order[first + np.arange(cnt.sum())]
        if off == (0, 0, 0):
            m = j > i
            i, j = i[m], j[m]
        d = np.linalg.norm(pos[i] - pos[j], axis=1)
        ov = r[i] + r[j] - d
        m = ov > 0
        overl.append(ov[m])
        pi_all.append(i[m])
        pj_all.append(j[m])
    ov = np.concatenate(overl) if overl else np.zeros(0)
    touch = np.zeros(n, dtype=np.int64)
    for a in pi_all + pj_all:
        np.add.at(touch, a, 1)
    wall_ov = []
    if box is not None:
        b = np.asarray(box, dtype=float).reshape(3, 2)
        for k in range(3):
            for side, val in ((0, b[k, 0]), (1, b[k, 1])):
                o = r - (pos[:, k] - val if side == 0 else val - pos[:, k])
                m = o > 0
                wall_ov.append(o[m])
                touch[m] += 1
    wov = np.concatenate(wall_ov) if wall_ov else np.zeros(0)
    rm = float(np.mean(r))
    return {"n": n, "pair_contacts": int(len(ov)), "wall_contacts": int(len(wov)),
            "contacts_per_particle": (2.0 * len(ov) + len(wov)) / n if n else 0.0,
            "mean_overlap_over_r": float(ov.mean() / rm) if len(ov) else 0.0,
            "max_overlap_over_r": float(ov.max() / rm) if len(ov) else 0.0,
            "mean_wall_overlap_over_r": float(wov.mean() / rm) if len(wov) else 0.0,
            "rattlers": int(np.sum(touch == 0))}


def flow_scene(n=100000, steps=15000, radius=1.0e-3, spacing=2.6, thermo_every=None, **kw):
    """The loose, flowing scene: lattice_scene's spheres (E = 1e7 Pa, rho = 2500, e = 0.5,
    mu = 0.5, dt = dt_rayleigh t_Rayleigh (default 0.2; bench/peers.py uses 0.15), skin 0.1 d) on a jittered cubic lattice of spacing
    ``spacing`` r (solid fraction 0.24 at 2.6) in a closed box of rigid planes whose side is
    60 diameters at n = 10^5 (scaled with n^(1/3)), collapsing and flowing onto the floor
    under gravity: the column is about as high as wide and falls about one bed height."""
    side = 60.0 * 2.0 * radius * (n / 1.0e5) ** (1.0 / 3.0)
    return lattice_scene(n=n, radius=radius, spacing=spacing, box_side=side, steps=steps,
                         thermo_every=thermo_every, **kw)


if __name__ == "__main__":  # quick smoke test: python bench/peers_lib.py [n] [steps]
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 500
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 500
    print(find_peers())
    sc = lattice_scene(n=n, steps=steps)
    for code in ("liggghts", "lammps"):
        t = time.time()
        r = run_peer(code, sc, os.path.join(_scratch_dir(), f"smoke_{code}"))
        print(code, r["version"], f"{r['seconds']:.3f}s", f"CN {r['cundall_number']:.3g}",
              f"RSS {r['peak_rss_bytes'] / 2**20:.1f} MiB", f"KE end {r['ke_history']['ke'][-1]:.4g} J",
              f"({time.time() - t:.1f}s total)")
