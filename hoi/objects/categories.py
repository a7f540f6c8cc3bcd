"""Parametric generators for the 13 AffordGrasp categories.

Object frame (all categories): metres; origin at the centre of the mesh's axis-aligned bounding box;
+z up, the object standing in its canonical upright pose on the plane z = mesh.bounds[0, 2] (flat
objects - knife, scissors, keyboard, laptop - lie on that plane); +x points to the object's main side
feature: the handle (mug, handle-bottle, saucepan), the spout (faucet), the nozzle (dispenser), the
blade tip (knife, scissors); keyboard and laptop have their back (hinge) at +y; the headphones' cups
face each other along x (worn pose, band up; it stands on the cup rims); the bag's straps arch in xz
planes.

A generator draws its parameters (PARAMS: metres; ratios for *_frac, taper, ratio; degrees for *_deg;
a 0/1 float picks a variant) from the rng in table order, builds each part from primitives and unions
them (hoi.objects.instance).
"""
from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

from schemas.taxonomy import CATEGORIES, LEVER, LIFT, PRESS, PULL, SUPPORT, TWIST
from schemas.taxonomy import HANDLE_GRASP as HG
from schemas.taxonomy import WRAP_GRASP as WRAP

from . import geometry as g
from .instance import ObjectInstance, Part, assemble

# The one part -> affordance table. A part lists the actions it affords, the first being its per-point
# label; () = Null. Part order here is the part order of every instance (a variant's missing part is
# skipped). Why not more: a pot body (~20 cm across), a bag body or a handled bottle's body (10–13 cm)
# cannot be wrapped by one hand, and a knife offers only its handle. Nothing here is offered that a
# ShadowHand grasp cannot pass the physics test on (ingest, default profile, 224 tries each, none
# accepted): wrapping the handled bottle's body, hooking (Lift) its handle (its 4–8 mm gap takes no
# finger), a jar lid (a 2–4 mm lip), a keyboard lying flat or a laptop lid; a Null pinch on the
# dispenser's nozzle or the laptop's hinge alone (so they belong to the pump head and the base).
PART_AFFORDANCES: dict[str, dict[str, tuple[int, ...]]] = {
    "bag":           {"body": (SUPPORT,), "strap": (HG, LIFT, PULL)},
    "bottle":        {"body": (WRAP,), "cap": (TWIST,)},
    "dispenser":     {"body": (WRAP,), "collar": (TWIST,), "pump-head": (PRESS,)},
    "earphone":      {"headband": (HG, LIFT), "ear-cup": (WRAP, PRESS)},
    "faucet":        {"base": (), "column": (), "spout": (), "lever": (LEVER, PRESS, PULL), "knob": (TWIST,)},
    "handle-bottle": {"body": (SUPPORT,), "handle": (HG,), "cap": (TWIST,)},
    "jar":           {"body": (WRAP,), "lid": (TWIST,)},
    "keyboard":      {"slab": (SUPPORT,), "keys": (PRESS,)},
    "knife":         {"handle": (HG,), "blade": ()},
    "laptop":        {"base": (SUPPORT,), "keys": (PRESS,), "lid": (LEVER,)},
    "mug":           {"body": (WRAP,), "handle": (HG,), "bottom": (SUPPORT,)},
    "pot":           {"body": (), "bottom": (SUPPORT,), "handle": (HG, LIFT), "lid": (), "lid-knob": (LIFT, PULL)},
    "scissors":      {"finger-loop": (HG, LEVER), "blade": (), "pivot": ()},
}


class Param(NamedTuple):
    lo: float
    hi: float
    integer: bool = False  # drawn uniformly from the integers lo..hi


def P(lo: float, hi: float) -> Param:
    return Param(lo, hi)


SWITCH = Param(0, 1, integer=True)

PARAMS: dict[str, dict[str, Param]] = {
    "bag": dict(width=P(0.26, 0.36), depth=P(0.08, 0.14), height=P(0.20, 0.30), top_taper=P(0.8, 1.0),
                corner_radius=P(0.01, 0.025), strap_rise=P(0.08, 0.14), strap_span_frac=P(0.35, 0.5),
                strap_width=P(0.02, 0.03), strap_thickness=P(0.005, 0.008)),
    "bottle": dict(height=P(0.18, 0.26), radius=P(0.028, 0.037), neck_radius=P(0.0105, 0.014),
                   shoulder_frac=P(0.55, 0.72), neck_height=P(0.02, 0.035), cap_height=P(0.014, 0.02),
                   cap_extra=P(0.0012, 0.0025)),
    "dispenser": dict(body_height=P(0.11, 0.17), radius=P(0.03, 0.042), neck_radius=P(0.011, 0.015),
                      shoulder_height=P(0.012, 0.025), neck_height=P(0.006, 0.010), collar_height=P(0.012, 0.018),
                      collar_extra=P(0.003, 0.005), stem_height=P(0.012, 0.025), stem_radius=P(0.0035, 0.005),
                      head_length=P(0.035, 0.05), head_width=P(0.02, 0.028), head_height=P(0.012, 0.018),
                      nozzle_length=P(0.015, 0.03), nozzle_radius=P(0.0028, 0.004)),
    "earphone": dict(head_width=P(0.12, 0.15), band_height=P(0.13, 0.17), band_width=P(0.025, 0.04),
                     band_thickness=P(0.006, 0.01), cup_radius=P(0.035, 0.045), cup_thickness=P(0.022, 0.032),
                     cushion_radius=P(0.008, 0.012)),
    "faucet": dict(base_radius=P(0.025, 0.034), base_height=P(0.008, 0.014), column_radius=P(0.014, 0.019),
                   column_height=P(0.09, 0.15), spout_reach=P(0.10, 0.16), spout_radius=P(0.008, 0.011),
                   spout_drop=P(0.025, 0.05), spout_height_frac=P(0.6, 0.8), has_lever=SWITCH,
                   lever_length=P(0.07, 0.10), lever_width=P(0.012, 0.018), lever_thickness=P(0.008, 0.012),
                   lever_tilt_deg=P(5, 20), knob_radius=P(0.018, 0.024), knob_height=P(0.02, 0.03)),
    "handle-bottle": dict(height=P(0.24, 0.30), radius=P(0.05, 0.065), neck_radius=P(0.016, 0.022),
                          shoulder_frac=P(0.6, 0.72), neck_height=P(0.02, 0.03), cap_height=P(0.015, 0.02),
                          cap_extra=P(0.0015, 0.003), handle_thickness=P(0.016, 0.022),
                          handle_width=P(0.02, 0.028), handle_reach=P(0.03, 0.038), handle_gap=P(0.004, 0.008),
                          handle_span_frac=P(0.6, 0.75), handle_top_frac=P(0.15, 0.35)),
    "jar": dict(height=P(0.08, 0.15), radius=P(0.032, 0.045), neck_ratio=P(0.82, 0.93),
                shoulder_height=P(0.008, 0.02), neck_height=P(0.01, 0.016), lid_height=P(0.014, 0.024),
                lid_extra=P(0.002, 0.004)),
    "keyboard": dict(width=P(0.36, 0.45), depth=P(0.12, 0.16), thickness=P(0.015, 0.022), rise=P(0.0, 0.01),
                     key_pitch=P(0.018, 0.0195), key_frac=P(0.78, 0.86), key_height=P(0.004, 0.008),
                     margin=P(0.008, 0.014)),
    "knife": dict(handle_length=P(0.10, 0.12), handle_height=P(0.02, 0.026), handle_thickness=P(0.014, 0.02),
                  bolster_length=P(0.008, 0.015), blade_length=P(0.12, 0.20), blade_height=P(0.025, 0.045),
                  blade_thickness=P(0.002, 0.003)),
    "laptop": dict(width=P(0.30, 0.36), depth=P(0.20, 0.25), base_thickness=P(0.014, 0.02),
                   lid_thickness=P(0.005, 0.008), open_angle_deg=P(95, 130), key_pitch=P(0.0175, 0.019),
                   key_height=P(0.001, 0.002)),
    "mug": dict(height=P(0.08, 0.105), radius=P(0.036, 0.045), taper=P(0.85, 1.0), wall=P(0.003, 0.0045),
                floor=P(0.004, 0.007), handle_thickness=P(0.007, 0.011), handle_width=P(0.010, 0.016),
                handle_reach=P(0.024, 0.032), handle_gap=P(0.003, 0.006), handle_half_span_frac=P(0.26, 0.32),
                handle_centre_frac=P(0.48, 0.55)),
    "pot": dict(radius=P(0.08, 0.12), height=P(0.07, 0.14), long_handle=SWITCH, lid_dome=P(0.008, 0.02),
                lid_extra=P(0.003, 0.006), knob_radius=P(0.012, 0.018), knob_height=P(0.015, 0.025),
                handle_height_frac=P(0.65, 0.85), side_handle_thickness=P(0.01, 0.014),
                side_handle_width=P(0.01, 0.016), side_handle_reach=P(0.026, 0.035),
                side_handle_span=P(0.05, 0.07), long_handle_length=P(0.15, 0.20),
                long_handle_width=P(0.022, 0.03), long_handle_thickness=P(0.012, 0.018),
                long_handle_tilt_deg=P(5, 15)),
    "scissors": dict(blade_length=P(0.075, 0.12), blade_width=P(0.012, 0.018), blade_thickness=P(0.0022, 0.003),
                     open_angle_deg=P(4, 20), thumb_inner_radius=P(0.011, 0.013),
                     finger_inner_length=P(0.035, 0.045), finger_inner_width=P(0.02, 0.024),
                     loop_thickness=P(0.007, 0.01), loop_depth=P(0.006, 0.008), shank_length=P(0.01, 0.022)),
}

X, Y, Z = np.eye(3)


def _shoulder(r_from: float, r_to: float, z_from: float, z_to: float, n: int = 10) -> list[tuple[float, float]]:
    """A cosine-eased shoulder from radius r_from at z_from to r_to at z_to (both ends included)."""
    t = np.linspace(0.0, 1.0, n)
    r = r_to + (r_from - r_to) * 0.5 * (1 + np.cos(np.pi * t))
    return list(zip(r, z_from + (z_to - z_from) * t))


def _disc(radius: float, z0: float, z1: float, rounding: float, segments: int = g.SMALL_SEGMENTS):
    return g.revolve([(0, z0), (radius, z0), (radius, z1), (0, z1)], rounding, segments)


def _foot(radius: float, height: float):
    """A low foot ring under a body that starts at z = height: the faces a palm supports."""
    return _disc(radius, 0.0, height + 0.002, 0.0008, g.BODY_SEGMENTS)


def _bottle_profile(radius, neck_radius, z_shoulder, z_neck, z_top):
    return [(0, 0), (radius, 0), *_shoulder(radius, neck_radius, z_shoulder, z_neck), (neck_radius, z_top), (0, z_top)]


def _key_grid(x_span: float, y_front: float, rows: int, pitch: float, space_row: bool):
    """Key centres (x, y, width-in-pitches) of a keyboard: `rows` rows back from y_front; the front
    row has a six-key-wide space bar in the middle."""
    cols = int(x_span // pitch)
    x0 = -0.5 * (cols - 1) * pitch
    keys = []
    for row in range(rows):
        y = y_front + row * pitch
        if row == 0 and space_row and cols > 10:
            first = (cols - 6) // 2
            keys += [(x0 + c * pitch, y, 1) for c in range(cols) if not first <= c < first + 6]
            keys.append((x0 + (first + 2.5) * pitch, y, 6))
        else:
            keys += [(x0 + c * pitch, y, 1) for c in range(cols)]
    return keys


def _key_caps(keys, pitch: float, frac: float, z_of_y, height: float):
    caps = []
    for x, y, span in keys:
        w, d = (span - 1 + frac) * pitch, frac * pitch
        z = z_of_y(y)
        caps.append(g.frustum((w, d), (w - 0.15 * d, 0.85 * d), z - 0.002, z + height, (x, y)))
    return caps


def _key_deck(keys, pitch: float, z_of_y):
    """A plate 0.5 mm proud of the surface, under the whole key field: the keyboard area, which a
    per-vertex annotator paints as the keys (without it the surface showing between the caps would
    belong to the slab or base, a fine checkerboard inside the area the keys afford)."""
    x_lo = min(x - span * pitch / 2 for x, _, span in keys)
    x_hi = max(x + span * pitch / 2 for x, _, span in keys)
    y_lo, y_hi = min(y for _, y, _ in keys) - pitch / 2, max(y for _, y, _ in keys) + pitch / 2
    r = 0.0002
    corners = [(x, y, z_of_y(y) + dz) for x in (x_lo + r, x_hi - r) for y in (y_lo + r, y_hi - r)
               for dz in (-0.001, 0.0005 - r)]
    return g.rounded_hull(corners, r)


def _bag(p):
    w, d, h, r = p["width"], p["depth"], p["height"], p["corner_radius"]
    wt = p["top_taper"] * w
    corners = [(sx * (ww / 2 - r), sy * (d / 2 - r), z) for ww, z in ((w, r), (wt, h - r))
               for sx in (-1, 1) for sy in (-1, 1)]
    body = g.rounded_hull(corners, r)
    span, embed = p["strap_span_frac"] * w, 0.015
    arc = g.ellipse_arc((0.0, h - embed), span / 2, p["strap_rise"] + embed, 0.0, 180.0, 48)
    y_strap = d / 2 - p["strap_width"] / 2 - 0.006
    straps = [g.tube(arc, (0, s * y_strap, 0), X, Z, p["strap_thickness"] / 2, p["strap_width"] / 2) for s in (-1, 1)]
    return {"body": [body], "strap": straps}


def _bottle(p):
    top = p["height"] - 0.002
    z_neck = top - p["neck_height"]
    body = g.revolve(_bottle_profile(p["radius"], p["neck_radius"], p["shoulder_frac"] * z_neck, z_neck, top), 0.002)
    cap = _disc(p["neck_radius"] + p["cap_extra"], p["height"] - p["cap_height"], p["height"], 0.0012)
    return {"body": [body], "cap": [cap]}


def _dispenser(p):
    zb, rn = p["body_height"], p["neck_radius"]
    top = zb + p["neck_height"]
    body = g.revolve(_bottle_profile(p["radius"], rn, zb - p["shoulder_height"], zb, top), 0.002)
    collar_top = zb - 0.001 + p["collar_height"]
    collar = _disc(rn + p["collar_extra"], zb - 0.001, collar_top, 0.0015)
    stem = g.cylinder(p["stem_radius"], collar_top - 0.002, collar_top + p["stem_height"] + 0.002)
    hl, hw, hh = p["head_length"], p["head_width"], p["head_height"]
    z_head = collar_top + p["stem_height"] + hh / 2
    head = g.rounded_box((hl, hw, hh), (0.25 * hl, 0, z_head), 0.3 * min(hw, hh))
    x0 = 0.75 * hl - 0.005
    nozzle = g.tube([(x0, 0.0), (x0 + 0.005 + p["nozzle_length"], 0.0)], (0, 0, z_head - 0.15 * hh), X, Y,
                    p["nozzle_radius"], p["nozzle_radius"])
    return {"body": [body], "collar": [collar], "pump-head": [stem, head, nozzle]}


def _earphone(p):
    R, T, c = p["cup_radius"], p["cup_thickness"], p["cushion_radius"]
    xc = p["head_width"] / 2 + T / 2 + c
    cup = g.revolve([(0, -T / 2), (R, -T / 2), (R, T / 2), (0, T / 2)], min(0.005, 0.25 * T), g.BODY_SEGMENTS)
    cushion = g.torus(R - c, c)
    cups = []
    for s in (-1, 1):
        cups.append(cup.rotate((0, 90, 0)).translate((s * xc, 0, 0)))
        cups.append(cushion.rotate((0, 90, 0)).translate((s * (xc - T / 2), 0, 0)))
    z0 = 0.4 * R
    arc = g.ellipse_arc((0.0, z0), xc, p["band_height"] - z0, 0.0, 180.0, 48)
    band = g.tube(arc, (0, 0, 0), X, Z, p["band_thickness"] / 2, p["band_width"] / 2)
    return {"headband": [band], "ear-cup": cups}


def _faucet(p):
    bh, rc = p["base_height"], p["column_radius"]
    top = bh + p["column_height"]
    base = _disc(p["base_radius"], 0.0, bh, 0.003, g.BODY_SEGMENTS)
    column = _disc(rc, bh - 0.002, top, 0.002)
    zs, reach, drop = bh + p["spout_height_frac"] * p["column_height"], p["spout_reach"], p["spout_drop"]
    bend = g.ellipse_arc((reach - drop, zs - drop), drop, drop, 90.0, 0.0, 12)
    spout = g.tube(np.concatenate([[[0.0, zs]], bend]), (0, 0, 0), X, Z, p["spout_radius"], p["spout_radius"])
    parts = {"base": [base], "column": [column], "spout": [spout]}
    if p["has_lever"]:
        hub = _disc(0.8 * rc, top - 0.002, top + 0.012, 0.002)
        length, t = p["lever_length"], p["lever_thickness"]
        bar = (g.rounded_box((length, p["lever_width"], t), (length / 2 - 0.01, 0, 0), 0.4 * t)
               .rotate((0, 180 + p["lever_tilt_deg"], 0)).translate((0, 0, top + 0.008)))
        parts["lever"] = [hub, bar]
    else:
        parts["knob"] = [_disc(p["knob_radius"], top - 0.002, top + p["knob_height"], 0.004)]
    return parts


def _handle_bottle(p):
    R, rn = p["radius"], p["neck_radius"]
    top = p["height"] - 0.002
    z_neck = top - p["neck_height"]
    z_sh = p["shoulder_frac"] * z_neck
    body = g.revolve(_bottle_profile(R, rn, z_sh, z_neck, top), 0.003)
    cap = _disc(rn + p["cap_extra"], p["height"] - p["cap_height"], p["height"], 0.0015)
    z_top = z_sh + p["handle_top_frac"] * (z_neck - z_sh)
    z_bottom = z_top * (1 - p["handle_span_frac"])
    r_top = rn + (R - rn) * 0.5 * (1 + np.cos(np.pi * p["handle_top_frac"]))
    embed, reach = 0.006, p["handle_reach"]
    path = g.loop_handle_path(r_top - embed, R - embed, R + p["handle_gap"] + reach, z_top, z_bottom, reach)
    handle = g.tube(path, (0, 0, 0), X, Z, p["handle_thickness"] / 2, p["handle_width"] / 2)
    return {"body": [body], "handle": [handle], "cap": [cap]}


def _jar(p):
    R, h = p["radius"], p["height"]
    rn = p["neck_ratio"] * R
    z_sh = h - p["neck_height"] - p["shoulder_height"]
    body = g.revolve([(0, 0), (R, 0), *_shoulder(R, rn, z_sh, z_sh + p["shoulder_height"], 6), (rn, h), (0, h)], 0.003)
    z_lid = h - p["neck_height"] + 0.002
    lid = _disc(rn + p["lid_extra"], z_lid, z_lid + p["lid_height"], 0.002, g.BODY_SEGMENTS)
    return {"body": [body], "lid": [lid]}


def _keyboard(p):
    w, d, t, rise, r = p["width"], p["depth"], p["thickness"], p["rise"], 0.004
    corners = [(sx * (w / 2 - r), sy * (d / 2 - r), z) for sx in (-1, 1) for sy in (-1, 1)
               for z in (r, t + (rise if sy > 0 else 0.0) - r)]
    slab = g.rounded_hull(corners, r)
    pitch, margin = p["key_pitch"], p["margin"]
    rows = min(6, int((d - 2 * margin) // pitch))
    keys = _key_grid(w - 2 * margin, -d / 2 + margin + pitch / 2, rows, pitch, space_row=True)

    def top(y):  # the slab's top under a key row
        return t + rise * (y + d / 2) / d

    caps = _key_caps(keys, pitch, p["key_frac"], top, p["key_height"])
    return {"slab": [slab], "keys": [_key_deck(keys, pitch, top), *caps]}


def _knife(p):
    hl, hh, ht = p["handle_length"], p["handle_height"], p["handle_thickness"]
    handle = g.rounded_box((hl, hh, ht), (-hl / 2, 0, 0), 0.4 * min(hh, ht))
    bl_len = p["bolster_length"]
    bolster = g.rounded_box((bl_len + 0.004, 0.9 * hh, 0.75 * ht), (bl_len / 2 - 0.002, 0, 0), 0.3 * 0.75 * ht)
    length, height, thick = p["blade_length"], p["blade_height"], p["blade_thickness"]
    x0, y_top = bl_len - 0.003, 0.4 * hh
    s = np.linspace(0.0, 1.0, 16)
    edge = np.stack([x0 + s * length, y_top - height + 0.85 * height * s ** 2.5], axis=1)
    spine = [(x0 + 0.9 * length, y_top - 0.03 * height), (x0, y_top)]
    blade = g.extrude_xy(np.concatenate([edge, spine]), -thick / 2, thick / 2)
    return {"handle": [handle, bolster], "blade": [blade]}


def _laptop(p):
    w, d, bt, lt = p["width"], p["depth"], p["base_thickness"], p["lid_thickness"]
    base = g.rounded_box((w, d, bt), (0, 0, bt / 2), 0.004)
    rh = 0.45 * bt
    y_hinge = d / 2 - rh
    hinge = (g.cylinder(rh, -0.35 * w, 0.35 * w, segments=24).rotate((0, 90, 0)).translate((0, y_hinge, bt)))
    pitch = p["key_pitch"]
    y_back = d / 2 - 0.025
    keys = _key_grid(w - 0.04, y_back - 5.5 * pitch, 6, pitch, space_row=True)
    caps = [_key_deck(keys, pitch, lambda y: bt), *_key_caps(keys, pitch, 0.82, lambda y: bt, p["key_height"])]
    theta = np.radians(p["open_angle_deg"])
    along = np.array([0, -np.cos(theta), np.sin(theta)])   # from the hinge to the lid's free edge
    back = np.array([0, np.sin(theta), np.cos(theta)])     # the lid's outer (non-screen) side
    r = 0.45 * lt
    hinge_point = np.array([0, y_hinge, bt])
    corners = [hinge_point + sx * (w / 2 - r) * X + s * along + q * back
               for sx in (-1, 1) for s in (r - 0.5 * rh, d - 0.005 - r) for q in (-0.05 * lt, 0.05 * lt)]
    lid = g.rounded_hull(corners, r)
    return {"base": [base, hinge], "keys": caps, "lid": [lid]}


def _mug(p):
    h, r_top, wall = p["height"], p["radius"], p["wall"]
    r_bot, foot = p["taper"] * r_top, 0.003
    floor = foot + p["floor"]

    def r_out(z):
        return r_bot + (r_top - r_bot) * (z - foot) / (h - foot)

    outline = [(0, foot), (r_bot, foot), (r_top, h), (r_top - wall, h), (r_out(floor) - wall, floor), (0, floor)]
    body = g.revolve(outline, 0.4 * wall)
    zc, half = p["handle_centre_frac"] * h, p["handle_half_span_frac"] * h
    embed, reach = 0.0015, p["handle_reach"]
    u_far = r_out(zc + half) + p["handle_gap"] + reach
    path = g.loop_handle_path(r_out(zc + half) - embed, r_out(zc - half) - embed, u_far, zc + half, zc - half, reach)
    handle = g.tube(path, (0, 0, 0), X, Z, p["handle_thickness"] / 2, p["handle_width"] / 2)
    return {"body": [body], "handle": [handle], "bottom": [_foot(r_bot - 0.004, foot)]}


def _pot(p):
    R, h, foot = p["radius"], p["height"], 0.003
    body = g.revolve([(0, foot), (R, foot), (R, h), (0, h)], 0.004)
    rl, z_lid = R + p["lid_extra"], h - 0.002
    dome_r = np.linspace(rl, 0.0, 8)[1:]
    dome = [(r, z_lid + 0.006 + p["lid_dome"] * (1 - (r / rl) ** 2)) for r in dome_r]
    lid = g.revolve([(0, z_lid), (rl, z_lid), (rl, z_lid + 0.006), *dome], 0.002)
    kr, kh = p["knob_radius"], p["knob_height"]
    zk = z_lid + 0.006 + p["lid_dome"] - 0.003
    neck = 0.55 * kr  # a mushroom knob: fingers hook under its cap
    knob = g.revolve([(0, zk), (neck, zk), (neck, zk + 0.6 * kh), (kr, zk + 0.6 * kh), (kr, zk + kh), (0, zk + kh)],
                     0.0015, g.SMALL_SEGMENTS)
    zh = p["handle_height_frac"] * h
    if p["long_handle"]:
        length, t = p["long_handle_length"], p["long_handle_thickness"]
        handles = [g.rounded_box((length + 0.01, p["long_handle_width"], t), (length / 2 - 0.005, 0, 0), 0.4 * t)
                   .rotate((0, -p["long_handle_tilt_deg"], 0)).translate((R - 0.005, 0, zh))]
    else:
        half, reach = p["side_handle_span"] / 2, p["side_handle_reach"]
        u_in = np.sqrt(R ** 2 - half ** 2) - 0.006
        path = g.loop_handle_path(u_in, u_in, R + 0.003 + reach, half, -half, reach)
        handles = [g.tube(path, (0, 0, zh), s * X, Y, p["side_handle_thickness"] / 2, p["side_handle_width"] / 2)
                   for s in (-1, 1)]
    return {"body": [body], "bottom": [_foot(R - 0.006, foot)], "handle": handles, "lid": [lid], "lid-knob": [knob]}


def _scissors_half(p, mirror: bool, z0: float):
    """One half in the closed pose, before opening: blade on +y, its loop across the pivot on -y
    (mirrored in y for the other half). The thumb half gets a round loop, the other a long one."""
    length, width, t = p["blade_length"], p["blade_width"], p["blade_thickness"]
    sy = -1.0 if mirror else 1.0
    outline = np.array([(-0.012, -0.006), (0.01, 0), (length, 0), (length - 0.003, 0.15 * width),
                        (0.5 * length, 0.7 * width), (0.0, width), (-0.012, 0.7 * width)])
    outline[:, 1] *= sy
    blade = g.extrude_xy(outline[::-1] if mirror else outline, z0, z0 + t)
    lt, depth, zc = p["loop_thickness"], p["loop_depth"], z0 + t / 2
    if mirror:
        a, b = p["finger_inner_length"] / 2 + lt / 2, p["finger_inner_width"] / 2 + lt / 2
    else:
        a = b = p["thumb_inner_radius"] + lt / 2
    centre = np.array([-(p["shank_length"] + 2 * a), -sy * (b + lt / 2 + 0.0015)])
    angle = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    ring = centre + np.stack([a * np.cos(angle), b * np.sin(angle)], axis=1)
    start = np.array([0.0, -0.001 * sy])
    nearest = ring[np.argmin(np.linalg.norm(ring - start, axis=1))]
    loop = g.tube(ring, (0, 0, zc), X, Y, lt / 2, depth / 2, closed=True)
    shank = g.tube([start, nearest], (0, 0, zc), X, Y, lt / 2, depth / 2)
    return blade, [loop, shank]


def _scissors(p):
    t = p["blade_thickness"]
    half_angle = p["open_angle_deg"] / 2
    blades, loops = [], []
    for mirror, z0, turn in ((False, 0.0, half_angle), (True, 0.8 * t, -half_angle)):
        blade, loop = _scissors_half(p, mirror, z0)
        blades.append(blade.rotate((0, 0, turn)))
        loops += [m.rotate((0, 0, turn)) for m in loop]
    pivot = g.cylinder(0.004, -0.0008, 1.8 * t + 0.0008)
    return {"finger-loop": loops, "blade": blades, "pivot": [pivot]}


BUILDERS = {"bag": _bag, "bottle": _bottle, "dispenser": _dispenser, "earphone": _earphone, "faucet": _faucet,
            "handle-bottle": _handle_bottle, "jar": _jar, "keyboard": _keyboard, "knife": _knife,
            "laptop": _laptop, "mug": _mug, "pot": _pot, "scissors": _scissors}
assert tuple(BUILDERS) == CATEGORIES == tuple(PARAMS) == tuple(PART_AFFORDANCES)


def sample_params(category: str, rng: np.random.Generator,
                  overrides: Mapping[str, float] | None = None) -> dict[str, float]:
    """Draw a category's parameters in table order, then apply and check `overrides`."""
    spec = _spec(category)
    params = {name: float(rng.integers(s.lo, s.hi + 1)) if s.integer else float(rng.uniform(s.lo, s.hi))
              for name, s in spec.items()}
    for name, value in (overrides or {}).items():
        if name not in spec:
            raise ValueError(f"{category}: unknown parameter {name!r}; expected one of {', '.join(spec)}")
        s, value = spec[name], float(value)
        if not s.lo <= value <= s.hi or (s.integer and value != round(value)):
            kind = "an integer in" if s.integer else "in"
            raise ValueError(f"{category}: parameter {name!r}={value} must be {kind} [{s.lo}, {s.hi}]")
        params[name] = value
    return params


def generate(category: str, rng: np.random.Generator, overrides: Mapping[str, float] | None = None) -> ObjectInstance:
    """A random instance of `category`; `overrides` pins parameters (e.g. a stored `instance.params`
    rebuilds that instance exactly, whatever the rng)."""
    params = sample_params(category, rng, overrides)
    built = BUILDERS[category](params)
    table = PART_AFFORDANCES[category]
    unknown = set(built) - set(table)
    if unknown:
        raise ValueError(f"{category}: parts {sorted(unknown)} missing from PART_AFFORDANCES")
    parts = [(Part(name, table[name]), built[name]) for name in table if name in built]
    return assemble(category, parts, params)


def _spec(category: str) -> dict[str, Param]:
    try:
        return PARAMS[category]
    except KeyError:
        raise ValueError(f"unknown category {category!r}; expected one of {', '.join(CATEGORIES)}") from None
