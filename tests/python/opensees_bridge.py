#!/usr/bin/env python3
"""Peer finite-element check of railquake's bridge: the same spans, bearings and piers built in
OpenSees (openseespy) from the parameters of bridge.toml, and its first natural modes.

Input: a JSON file with railquake's BridgeParams (the `bridge` section of the model, as serde writes
it). Output (stdout): JSON {"modes": [{"freq_hz", "kind", "span"}]} for the lowest N modes.

The model is built here independently of src/sim/bridge.rs, from the geometry the parameters
describe:
- each girder span is its own chain of 3-D elastic beam-column elements on the shear-centre axis
  (consistent mass, `-cMass`), x along the track, z up;
- piers are vertical elastic beam-columns, fixed at the base, their top at the bearing seat, a depth
  `depth_below_shear_centre_m` below the girder axis;
- each girder end rests on two bearings at y = +-half_spacing_m on the bearing seat: zero-length
  springs (vertical, lateral, longitudinal; the span start is the fixed bearing, the end the sliding
  one) between a point rigidly linked to the girder end and one rigidly linked to the pier top (or
  fixed, at the abutments).
OpenSees' consistent mass gives a beam the polar mass rho*J/A; the girder's and piers' own polar mass
(density times the sum of the bending inertias, plus the secondary dead load's) is made up by a
parallel element with negligible stiffness that carries only the missing polar mass.
"""

import json
import math
import sys

import openseespy.opensees as ops


def build(p):
    g, pier, br = p["girder"], p["pier"], p["bearing"]
    ns, ne = g["span_count"], g["elements_per_span"]
    span = g["span_length_m"]
    le = span / ne
    mass_g = g["density_kg_per_m3"] * g["area_m2"] + g["secondary_dead_load_kg_per_m"]
    polar_g = (
        g["density_kg_per_m3"] * (g["vertical_inertia_m4"] + g["lateral_inertia_m4"])
        + g["secondary_polar_inertia_kg_m2_per_m"]
    )
    e_g = g["elastic_modulus_pa"]
    gs_g = e_g / (2.0 * (1.0 + g["poisson_ratio"]))
    hb = br["depth_below_shear_centre_m"]
    hp = pier["height_m"]
    npe = pier["elements"]
    mass_p = pier["density_kg_per_m3"] * pier["area_m2"]
    polar_p = pier["density_kg_per_m3"] * (
        pier["lateral_inertia_m4"] + pier["longitudinal_inertia_m4"]
    )
    e_p = pier["elastic_modulus_pa"]
    gs_p = e_p / (2.0 * (1.0 + pier["poisson_ratio"]))

    ops.wipe()
    ops.model("basic", "-ndm", 3, "-ndf", 6)
    ops.geomTransf("Linear", 1, 0.0, 0.0, 1.0)  # girders: local z = global z
    ops.geomTransf("Linear", 2, 1.0, 0.0, 0.0)  # piers: local z = global x
    tag = {"node": 0, "ele": 0, "mat": 0}

    def new(kind):
        tag[kind] += 1
        return tag[kind]

    def polar_makeup(i, j, transf, mass, polar, area, torsion):
        """A stiffness-free parallel element carrying the polar mass OpenSees' own lacks."""
        missing = polar - mass * torsion / area
        if missing > 0.0:
            rho = 1e-6 * mass  # translational mass negligible (1 ppm)
            ops.element("elasticBeamColumn", new("ele"), i, j, 1.0, 1e-3, 1e-3,
                        missing / rho, 1e-9, 1e-9, transf, "-mass", rho, "-cMass")

    girder = {}  # (span, j) -> node
    nodes = {}  # node -> ("girder", span) or ("pier", q)
    for s in range(ns):
        for j in range(ne + 1):
            n = new("node")
            ops.node(n, s * span + j * le, 0.0, 0.0)
            girder[(s, j)] = n
            nodes[n] = ("girder", s)
        for j in range(ne):
            a, b = girder[(s, j)], girder[(s, j + 1)]
            ops.element("elasticBeamColumn", new("ele"), a, b, g["area_m2"], e_g, gs_g,
                        g["torsion_constant_m4"], g["vertical_inertia_m4"],
                        g["lateral_inertia_m4"], 1, "-mass", mass_g, "-cMass")
            polar_makeup(a, b, 1, mass_g, polar_g, g["area_m2"], g["torsion_constant_m4"])
    pier_top = {}
    for q in range(ns - 1):
        x = (q + 1) * span
        chain = []
        for j in range(npe + 1):
            n = new("node")
            ops.node(n, x, 0.0, -hb - hp + j * hp / npe)
            chain.append(n)
            nodes[n] = ("pier", q)
        ops.fix(chain[0], 1, 1, 1, 1, 1, 1)
        for a, b in zip(chain, chain[1:]):
            ops.element("elasticBeamColumn", new("ele"), a, b, pier["area_m2"], e_p, gs_p,
                        pier["torsion_constant_m4"], pier["longitudinal_inertia_m4"],
                        pier["lateral_inertia_m4"], 2, "-mass", mass_p, "-cMass")
            polar_makeup(a, b, 2, mass_p, polar_p, pier["area_m2"], pier["torsion_constant_m4"])
        pier_top[q + 1] = chain[-1]

    mats = {}

    def spring(k):
        if k not in mats:
            mats[k] = new("mat")
            ops.uniaxialMaterial("Elastic", mats[k], k)
        return mats[k]

    ky, kz = br["lateral_stiffness_n_per_m"], br["vertical_stiffness_n_per_m"]
    for support in range(ns + 1):
        x = support * span
        ends = []
        if support >= 1:
            ends.append((girder[(support - 1, ne)], br["longitudinal_sliding_stiffness_n_per_m"]))
        if support < ns:
            ends.append((girder[(support, 0)], br["longitudinal_fixed_stiffness_n_per_m"]))
        for gnode, kx in ends:
            for side in (1.0, -1.0):
                y = side * br["half_spacing_m"]
                top = new("node")
                ops.node(top, x, y, -hb)
                ops.rigidLink("beam", gnode, top)
                seat = new("node")
                ops.node(seat, x, y, -hb)
                if support in pier_top:
                    ops.rigidLink("beam", pier_top[support], seat)
                else:
                    ops.fix(seat, 1, 1, 1, 1, 1, 1)
                mat = [spring(k) for k in (kx, ky, kz) if k > 0.0]
                dirs = [d for d, k in zip((1, 2, 3), (kx, ky, kz)) if k > 0.0]
                ops.element("zeroLength", new("ele"), seat, top, "-mat", *mat, "-dir", *dirs)
    return nodes, le, hp / npe, mass_g, polar_g, mass_p


def classify(mode, nodes, le, lp, mass_g, polar_g, mass_p, ns):
    """Kind and span of a mode by lumped kinetic-energy shares (the grouping of bridge.rs)."""
    energy = {"vertical": 0.0, "lateral": 0.0, "torsional": 0.0, "longitudinal": 0.0, "pier": 0.0}
    span_energy = [0.0] * ns
    for n, (where, idx) in nodes.items():
        v = ops.nodeEigenvector(n, mode)
        if where == "girder":
            m, ip = mass_g * le, polar_g * le
            ev = {"longitudinal": m * v[0] ** 2, "lateral": m * v[1] ** 2,
                  "vertical": m * v[2] ** 2, "torsional": ip * v[3] ** 2}
            for k, e in ev.items():
                energy[k] += e
            span_energy[idx] += sum(ev.values())
        else:
            energy["pier"] += mass_p * lp * (v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    total = sum(energy.values())
    if energy["longitudinal"] > 0.5 * total:
        kind = "longitudinal"
    else:
        kind = max(energy, key=lambda k: (energy[k], k))
    return kind, 1 + max(range(ns), key=lambda s: span_energy[s])


def main():
    with open(sys.argv[1]) as f:
        p = json.load(f)
    count = int(sys.argv[2]) if len(sys.argv) > 2 else 20
    nodes, le, lp, mass_g, polar_g, mass_p = build(p)
    ops.constraints("Transformation")
    ops.numberer("RCM")
    ops.system("FullGeneral")
    lam = ops.eigen("-fullGenLapack", count)
    modes = []
    for i, l in enumerate(lam):
        kind, span = classify(i + 1, nodes, le, lp, mass_g, polar_g, mass_p,
                              p["girder"]["span_count"])
        modes.append({"freq_hz": math.sqrt(l) / (2.0 * math.pi), "kind": kind, "span": span})
    json.dump({"modes": modes, "solver": "OpenSees " + ops.version()}, sys.stdout)
    print()


if __name__ == "__main__":
    main()
