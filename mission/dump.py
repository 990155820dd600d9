"""Mission -> mission-file text (the inverse of :func:`mission.load.parse`; defaults written out)."""

from __future__ import annotations

from typing import Any

import yaml

from .model import SLOT_KEYS, Mission, SimulationSpec


def _simulation(s: SimulationSpec) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if s.duration_s is not None:
        out["duration_s"] = s.duration_s
    if s.wind:
        out["wind"] = [{"t_s": k.t_s, "velocity_mps": list(k.velocity_mps)} for k in s.wind]
    out["mass_scale"] = s.mass_scale
    if s.vehicles:
        out["vehicles"] = [
            {
                "sysid": v.sysid,
                **({"mass_scale": v.mass_scale} if v.mass_scale is not None else {}),
                "wind_gain": v.wind_gain,
            }
            for v in s.vehicles
        ]
    if s.commands:
        out["commands"] = {c.command: c.t_s for c in s.commands}
    out["delay_ticks"] = s.delay_ticks
    out["substeps"] = s.substeps
    return out


def to_document(m: Mission) -> dict[str, Any]:
    """The mission as the plain mapping a mission file holds."""
    doc: dict[str, Any] = {"format_version": m.format_version}
    if m.name is not None:
        doc["name"] = m.name
    doc["fleet"] = [
        {
            "sysid": f.sysid,
            **({"name": f.name} if f.name is not None else {}),
            "start_m": list(f.start_m),
            "psi_deg": f.psi_deg,
        }
        for f in m.fleet
    ]
    doc["topology"] = [
        {"sysid": t.sysid, "scheme": t.scheme, **({"leaders": list(t.leaders)} if t.leaders else {})}
        for t in m.topology
    ]
    forms: dict[str, Any] = {}
    for f in m.formations:
        slots = []
        for s in f.slots:
            d: dict[str, Any] = {"sysid": s.sysid}
            if s.scheme == "leader":
                d["offset_m"] = list(s.params[:3])
                d["psi_deg"] = s.params[3]
            else:
                d.update(zip(SLOT_KEYS[s.scheme], s.params, strict=True))
            slots.append(d)
        fd: dict[str, Any] = {}
        if f.min_separation_m is not None:
            fd["min_separation_m"] = f.min_separation_m
        fd["slots"] = slots
        forms[f.name] = fd
    doc["formations"] = forms
    doc["initial_formation"] = m.initial_formation
    doc["timeline"] = [
        {
            "formation": e.formation,
            "transition_s": e.transition_s,
            **({"at_s": e.at_s} if e.at_s is not None else {"on_command": e.on_command}),
        }
        for e in m.timeline
    ]
    p = m.path
    pd: dict[str, Any] = {}
    if p.start_m is not None:
        pd["start_m"] = list(p.start_m)
    pd["psi_deg"] = p.psi_deg
    if p.velocity_mps is not None:
        pd["velocity_mps"] = list(p.velocity_mps)
    else:
        pd["waypoints"] = [{"to_m": list(w.to_m), "speed_mps": w.speed_mps} for w in p.waypoints]
        pd["blend_s"] = p.blend_s
    doc["path"] = pd
    gains: Any = m.control.gains_preset
    if m.control.gains:
        gains = {"preset": m.control.gains_preset}
        for g in m.control.gains:
            gains[g.scheme] = {"lambda": list(g.lam), "k": list(g.k), "delta": list(g.delta)}
    doc["control"] = {"rate_hz": m.control.rate_hz, "gains": gains}
    if m.control.lalpha_frame != "body":  # the default stays unwritten, as files before the key have it
        doc["control"]["lalpha_frame"] = m.control.lalpha_frame
    doc["min_separation_m"] = m.min_separation_m
    if m.simulation is not None:
        doc["simulation"] = _simulation(m.simulation)
    return doc


def dump(m: Mission) -> str:
    """Mission-file YAML text that :func:`mission.load.parse` reads back to an equal mission."""
    return yaml.safe_dump(
        to_document(m), sort_keys=False, allow_unicode=True, default_flow_style=None, width=110
    )
