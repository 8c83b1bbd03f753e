"""Design of the bundled ``problems/airspace_central_europe.toml`` (not a benchmark: it
writes the problem file; rerun to regenerate it).

A designed scenario, not recorded traffic: for every pair of the airports below whose
great-circle route passes within ``PASS_KM`` of the sector centre (Nuremberg, 49.50° N
11.08° E), a flight enters the circular sector of radius ``SECTOR_KM`` where the route
crosses its boundary and must leave where the route crosses it again. Flights are taken
in a fixed order (by the pair's closest approach) and kept when their entry point is at
least ``SPACING_KM`` from every kept entry and their exit point from every kept exit
(the loader needs starts and goals at least separation + one step apart). Flight levels
follow the semicircular rule (eastbound FL330/350/370, westbound FL340/360/380).
Airport coordinates are the aerodrome reference points rounded to 0.01°.

Run from the repository root: ``python benchmarks/airspace_design.py``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

AIRPORTS = {
    "LHR": (51.47, -0.45), "CDG": (49.01, 2.55), "AMS": (52.31, 4.76), "BRU": (50.90, 4.48),
    "FRA": (50.03, 8.57), "MUC": (48.35, 11.79), "ZRH": (47.46, 8.55), "GVA": (46.24, 6.11),
    "VIE": (48.11, 16.57), "PRG": (50.10, 14.26), "WAW": (52.17, 20.97), "BER": (52.37, 13.50),
    "HAM": (53.63, 9.99), "CPH": (55.62, 12.66), "ARN": (59.65, 17.92), "OSL": (60.19, 11.10),
    "FCO": (41.80, 12.25), "MXP": (45.63, 8.72), "BCN": (41.30, 2.08), "MAD": (40.47, -3.56),
    "LIS": (38.77, -9.13), "DUB": (53.42, -6.27), "MAN": (53.35, -2.28), "BUD": (47.44, 19.26),
    "ATH": (37.94, 23.94), "IST": (41.26, 28.74), "OTP": (44.57, 26.09), "HEL": (60.32, 24.96),
    "LYS": (45.73, 5.08), "NCE": (43.66, 7.22), "VCE": (45.51, 12.35), "ZAG": (45.74, 16.07),
    "KRK": (50.08, 19.78), "DUS": (51.29, 6.77), "STR": (48.69, 9.22), "CGN": (50.87, 7.14),
    "LUX": (49.63, 6.21), "EDI": (55.95, -3.37), "BEG": (44.82, 20.31), "SOF": (42.70, 23.41),
}
CENTRE = (49.50, 11.08)
SECTOR_KM, PASS_KM, SPACING_KM = 300.0, 200.0, 15.0
R_E_KM = 6371.0088
OUT = Path(__file__).resolve().parent.parent / "problems" / "airspace_central_europe.toml"


def unit(lat: float, lon: float) -> np.ndarray:
    la, lo = math.radians(lat), math.radians(lon)
    return np.array([math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)])


def latlon(v: np.ndarray) -> tuple[float, float]:
    v = v / np.linalg.norm(v)
    return math.degrees(math.atan2(v[2], math.hypot(v[0], v[1]))), math.degrees(
        math.atan2(v[1], v[0]))


def crossings(a: np.ndarray, b: np.ndarray, c: np.ndarray, rad: float):
    """Entry and exit of the arc a -> b through the cap of angular radius rad about c,
    and the arc's closest approach to c (rad); None if it does not cross twice."""
    w = math.acos(np.clip(a @ b, -1, 1))
    t = b - (a @ b) * a
    t /= np.linalg.norm(t)
    s = np.linspace(0, w, 20001)
    pts = np.cos(s)[:, None] * a + np.sin(s)[:, None] * t
    ang = np.arccos(np.clip(pts @ c, -1, 1))
    inside = ang < rad
    if inside[0] or inside[-1] or not inside.any():
        return None
    i0 = int(np.argmax(inside))
    i1 = len(inside) - 1 - int(np.argmax(inside[::-1]))
    return pts[i0], pts[i1], float(ang.min())


def design() -> list[dict]:
    c = unit(*CENTRE)
    cand = []
    names = list(AIRPORTS)
    for o in names:
        for d in names:
            if o == d:
                continue
            x = crossings(unit(*AIRPORTS[o]), unit(*AIRPORTS[d]), c, SECTOR_KM / R_E_KM)
            if x is not None and x[2] * R_E_KM <= PASS_KM:
                cand.append((x[2], o, d, x[0], x[1]))
    cand.sort(key=lambda e: (round(e[0], 9), e[1], e[2]))
    kept: list[tuple] = []
    lim = math.cos(SPACING_KM / R_E_KM)
    for e in cand:
        if all(e[3] @ k[3] < lim and e[4] @ k[4] < lim for k in kept):
            kept.append(e)
    flights = []
    for _, o, d, s, g in kept:
        east = AIRPORTS[d][1] > AIRPORTS[o][1]
        fl = (330, 350, 370) if east else (340, 360, 380)
        level = fl[len(flights) % 3]
        flights.append({"name": f"{o}-{d}", "start": latlon(s), "goal": latlon(g),
                        "fl": level})
    return flights


def main() -> None:
    flights = design()
    lines = [
        'family = "sphere"',
        f'title = "{len(flights)} flights cross a 600 km-wide sector over central Europe with '
        '5 nmi horizontal separation (designed)"',
        'description = """A DESIGNED scenario (not recorded traffic), written by '
        'benchmarks/airspace_design.py: for every pair of 40 European airports whose '
        f'great-circle route passes within {PASS_KM:g} km of Nuremberg (49.50 N 11.08 E), '
        f'a flight enters the circular sector of radius {SECTOR_KM:g} km where its route '
        'crosses the boundary and must leave where the route crosses it again; flights whose '
        f'entry or exit point lies within {SPACING_KM:g} km of an earlier one are dropped. '
        'Flight levels follow the semicircular rule, but separation is horizontal only, as in '
        'the thesis (section 5.5): every pair at least 5 nmi (9.26 km) apart at all times. '
        'Spherical Earth of mean radius 6371.0088 km, geocentric coordinates rounded to '
        '1e-4 deg."""',
        'units = { length = "km", angle = "deg", time = "s" }',
        "",
        "[sphere]",
        "earth = true",
        "",
        "[team]",
        'separation_distance = "5 nmi"',
        "",
        "[graph]",
        'topology = "virtual_leaders"',
        "",
        "[consensus]",
        'protocol = "reconfigure"',
        "gain = 0.025               # 1/s (gain * dt = 0.5)",
        "dt = 20.0                  # s; a jet at 250 m/s flies 5 km",
        "max_step = 0.045           # deg of arc per step (5.0 km)",
        "max_steps = 3000",
        "goal_tolerance = 0.001     # deg (111 m)",
        "",
        "[method]",
        'default = "relax"',
        "",
        "[method.scp]",
        "time_budget = 20.0         # s: the SCP (an anytime method) keeps its best feasible plan",
    ]
    for f in flights:
        lines += ["", "[[agents]]", f'name = "{f["name"]}"',
                  f"start_latlon = [{f['start'][0]:.4f}, {f['start'][1]:.4f}]",
                  f"goal_latlon = [{f['goal'][0]:.4f}, {f['goal'][1]:.4f}]",
                  f'altitude = "{f["fl"] * 100} ft"']
    OUT.write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT} ({len(flights)} flights)")


if __name__ == "__main__":
    main()
