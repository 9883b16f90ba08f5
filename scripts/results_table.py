"""docs/results.md from the `itdnet eval` outputs of scripts/results.sh (standard library only).

python3 scripts/results_table.py RUNS/eval docs/results.md

Each run folder is SET_WEATHER_ROW: SET is a kitti sequence (00, 07), apollo, boreas-easy or
boreas-hard; ROW one of ROWS.
"""

import json
import sys
from pathlib import Path

import heldout_table  # beside this script
import sensors_table

ROWS = {
    "scancontext": "Scan Context (training-free)",
    "ot_direct": "OT (Direct)",
    "direct": "ITDNet-P (Direct)",
    "ot_separate": "OT + ITDNet-D (Separate)",
    "separate": "ITDNet-P + ITDNet-D (Separate)",
    "union": "ITDNet (Union)",
    "union_raw": "the shipped LPR without its LDR",
    "auto": "the shipped graphs as restore=auto runs them (LDR only where no match)",
    "fused": "the shipped graphs fused with Scan Context (itdnet-sc)",
    "untrained0": "untrained LPR, seed 0 (the shipped graphs' initialisation)",
    "untrained1": "untrained LPR, seed 1",
    "untrained2": "untrained LPR, seed 2",
}
ABLATION = {
    "full": "ITDNet (Union), 6 epochs",
    "no_fmx": "without FMX (the DDM mixes in space only)",
    "no_sag": "without SAG",
    "no_mft": "without MFT",
    "no_wpn": "without WPN (one NetVLAD, on the finest scale)",
}
WEATHERS = ("snow", "fog", "rain")
KITTI = [(s, w) for s in ("00", "07") for w in WEATHERS]
APOLLO = [("apollo", w) for w in WEATHERS]
BOREAS = [("boreas-easy", "snow"), ("boreas-hard", "snow")]
FULL = ("recall@1", "recall@5", "recall@1%", "f1max")


def metric(result: dict, key: str) -> float | None:
    """A place-recognition metric (R@N, F1max) from results.json's "place", or SSIM / FSS."""
    return result["place"][key] if key in result["place"] else result.get(key)


def cell(result: dict | None, keys) -> str:
    if result is None:
        return "-"
    values = [metric(result, k) for k in keys]
    return " / ".join("-" if v is None else f"{v:.2f}" for v in values)


def mean_cell(found: list, keys) -> str:
    """The mean of each metric over the runs present (every column's, or '-')."""
    if any(r is None for r in found):
        return "-"
    means = [sum(metric(r, k) for r in found) / len(found) for k in keys]
    return " / ".join(f"{v:.2f}" for v in means)


def table(results: dict, columns: list, keys, heading, rows: dict = ROWS) -> list[str]:
    """One row per method of `rows` present, one cell per (set, weather) column, and their mean."""
    lines = [
        "| method | " + " | ".join(heading(s, w) for s, w in columns) + " | mean |",
        "|---|" + "---|" * (len(columns) + 1),
    ]
    for name, label in rows.items():
        found = [results.get((s, w, name)) for s, w in columns]
        if all(r is None for r in found):
            continue
        cells = " | ".join(cell(r, keys) for r in found)
        lines.append(f"| {label} | {cells} | {mean_cell(found, keys)} |")
    return lines


def regression(results: dict) -> list[str]:
    """What training adds: the shipped Union's mean R@1 against its untrained
    initialisations' per protocol, as a section; none without those rows."""
    protocols = [
        ("Weather-KITTI", KITTI),
        ("Weather-Apollo", APOLLO),
        ("Boreas", BOREAS),
    ]
    seeds = ("untrained0", "untrained1", "untrained2")

    def mean_r1(columns, name):
        found = [results.get((s, w, name)) for s, w in columns]
        if any(r is None for r in found):
            return None
        return sum(r["place"]["recall@1"] for r in found) / len(found)

    lines = []
    for protocol, columns in protocols:
        union, untrained = (
            mean_r1(columns, "union"),
            [mean_r1(columns, n) for n in seeds],
        )
        if union is None or None in untrained:
            continue
        shown = " / ".join(f"{u:.3f}" for u in untrained)
        lines.append(
            f"| {protocol} | {union:.3f} | {shown} | {union - untrained[0]:+.3f} | "
            f"{union - max(untrained):+.3f} |"
        )
    if not lines:
        return []
    return [
        "## What training adds: mean R@1",
        "",
        "The shipped Union graphs against the untrained initialisations of their LPR (the",
        "`bev` preset at seeds 0, 1 and 2, seed 0 the shipped graphs' own; scripts/untrained.sh),",
        "each protocol's cells below averaged.",
        "",
        "| protocol | shipped Union | untrained, seeds 0 / 1 / 2 | gain over seed 0 | over the best seed |",
        "|---|---|---|---|---|",
        *lines,
        "",
    ]


def ablation(results: dict) -> list[str]:
    """The ablation's section, where scripts/ablation.sh's runs were scored."""
    rows = table(
        results, KITTI, ("recall@1", "recall@1%"), lambda s, w: f"{s} {w}", ABLATION
    )
    if len(rows) == 2:  # the heading rows alone
        return []
    return [
        "## Ablation (kitti twin): R@1 / R@1%",
        "",
        "Union trained for 6 epochs (`scripts/ablation.sh`), the full network and each variant",
        "with one component switched off (`--ablate`), with the same data, seed and schedule.",
        "One seed at six epochs: differences of this size are within the spread between seeds",
        "(docs/union_vs_direct.md), so the table is no evidence for or against a component yet.",
        "",
        *rows,
        "",
    ]


def restoration(results: dict) -> list[str]:
    lines = ["| method | FSS | SSIM | R@1 | R@1% |", "|---|---|---|---|---|"]
    # Not auto: its SSIM and FSS are every restored query's, not the answering pass's.
    for name in ("direct", "ot_separate", "separate", "union", "union_raw"):
        found = [results.get(("07", w, name)) for w in WEATHERS]
        if all(r is None for r in found):
            continue
        means = mean_cell(found, ("fss", "ssim", "recall@1", "recall@1%"))
        cells = " | ".join(["-"] * 4) if means == "-" else means.replace(" / ", " | ")
        lines.append(f"| {ROWS[name]} | {cells} |")
    return lines


def targets(results: dict) -> list[str]:
    """Issue 8's targets against what was measured on the kitti twin, as a section; none
    without the Separate and Direct runs."""
    order = [
        (s, w)
        for s, w in KITTI
        if all((s, w, n) in results for n in ("union", "separate", "direct"))
    ]
    if not order:
        return []

    def r1(case, name):
        return results[(*case, name)]["place"]["recall@1"]

    def held(better, worse, judged=True) -> str:
        cells = sum(r1(c, better) >= r1(c, worse) for c in order)
        verdict = ("yes" if cells == len(order) else "no") if judged else "-"
        return f"{cells} of {len(order)} cells | {verdict}"

    found = [results.get((*c, "union")) for c in KITTI]
    means = [
        sum(metric(r, k) for r in found) / len(found) for k in ("recall@1", "recall@1%")
    ]
    met = "yes" if means[0] >= 0.85 and means[1] >= 0.95 else "no"
    return [
        "## Targets",
        "",
        "| target (issue 8) | measured | met |",
        "|---|---|---|",
        f"| Union >= Separate in R@1, every kitti weather | {held('union', 'separate')} |",
        f"| Separate >= Direct in R@1, every kitti weather | {held('separate', 'direct')} |",
        f"| (not a target: Union >= Direct in R@1) | {held('union', 'direct', judged=False)} |",
        f"| Union mean R@1 / R@1% on 00 and 07 >= 0.85 / 0.95 | {means[0]:.2f} / {means[1]:.2f} | {met} |",
        "",
    ]


def every_run(results: dict) -> list[str]:
    lines = [
        "| set | weather | method | R@1 | R@5 | R@1% | F1max | SSIM | FSS | queries counted | database | providers |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (where, weather, name), r in sorted(results.items()):
        p = r["place"]
        # auto's SSIM and FSS are every restored query's, not the answering pass's.
        restored = (
            ("-", "-") if name == "auto" else (cell(r, ["ssim"]), cell(r, ["fss"]))
        )
        providers = " / ".join(r["config"].get("providers") or ["-"])
        lines.append(
            f"| {where} | {weather} | {(ROWS | ABLATION).get(name, name)} | {p['recall@1']:.3f} | {p['recall@5']:.3f} | "
            f"{p['recall@1%']:.3f} | {p['f1max']:.3f} | {restored[0]} | {restored[1]} | "
            f"{p['queries_counted']} | {r['database']} | {providers} |"
        )
    return lines


def main() -> None:
    runs, out = Path(sys.argv[1]), Path(sys.argv[2])
    before = out.read_text() if out.exists() else ""
    results = {}
    for path in sorted(runs.glob("*/results.json")):
        where, weather, name = path.parent.name.split("_", 2)
        results[where, weather, name] = json.loads(path.read_text())
    some = results[("07", "snow", "union")]
    lines = [
        "# Results on the synthetic twins",
        "",
        "Every number below was produced by `itdnet eval` (Rust: decoding, the projection, the",
        "exported graphs through ONNX Runtime, the metrics), regenerated by",
        "",
        "    scripts/train_kitti_twin.sh && scripts/results.sh",
        "",
        "Every model was trained on the kitti twin only (`onnx/MODEL_CARD.md`: how, how long, and",
        "its limits). These are results on synthetic data: they are not the paper's Weather-KITTI,",
        "Weather-Apollo or Boreas numbers and must not be compared with them as such.",
        "",
        "The rows are the graphs shipped in onnx/ (Union: the LDR restores every weather query",
        "before the LPR describes it; the shipped LPR without its LDR; the two passes of the",
        "service's default `restore=auto`, which restores a query only when its nearest place",
        "is no match as it came, and keeps the nearer of its answers; the graphs fused with",
        "Scan Context) against Scan Context, and the untrained initialisations of the shipped",
        "LPR at three seeds as the regression rows (issue 13: what training adds). The paper's",
        "other rows (OT, the OverlapTransformer-style baseline; Direct; Separate) appear when",
        "scripts/train_kitti_twin.sh's exports are in RUNS, the ablation when scripts/ablation.sh's",
        "are; the tables of the first training recipe's runs, which issue 13 started from, are",
        "kept in docs/results_first_recipe.md.",
        "",
        *targets(results),
        *regression(results),
        "## Weather-KITTI protocol: R@1 / R@1%",
        "",
        "The kitti twin (`itdnet simulate --world kitti`), trained on 03-06 and 08-10, tested on",
        "00 (every 5th frame) and 07 (every 2nd frame) under the weather twin's mixed severities",
        "(`itdnet weather-twin`). Database: the clean scans; queries: the same frames under the",
        "weather; a query counts when a database scan more than 50 source frames earlier lies",
        "within 5 m.",
        "",
        *table(results, KITTI, ("recall@1", "recall@1%"), lambda s, w: f"{s} {w}"),
        "",
        "## Weather-Apollo protocol: R@1 / R@5 / R@1% / F1max",
        "",
        "The apollo twin (`itdnet simulate --world apollo --stride 5`): run 01 (9 days later, at",
        "0.87 of the speed) under moderate snow, fog or rain (`itdnet weather --sequences 01`)",
        "against the clean run 00; a true match within 5 m. The kitti models, not retrained, as",
        "the paper does (the same sensor).",
        "",
        *table(results, APOLLO, FULL, lambda s, w: w),
        "",
        "## Boreas protocol: R@1 / R@5 / R@1% / F1max",
        "",
        "The boreas twin (`itdnet simulate --world boreas --stride 5`, a 128-beam vls128): runs 01",
        "(forward, a month later) and 02 (reverse, the opposite lane) in heavy snow against the",
        "clean run 00; easy = 01, hard = 01 and 02; a true match within 15 m. Limit: the paper",
        "trains a Boreas model on 128 x 1920 images; here the kitti models, trained on the",
        "HDL-64E twin, read the 128-beam scans as a vls128 map would (`--sensor vls128`): its",
        "beams as the 64 rows of their image over the sensor's own vertical field, the",
        "bird's-eye branch given those rows' elevations. A cross-sensor test.",
        "",
        *table(results, BOREAS, FULL, lambda s, w: s.removeprefix("boreas-")),
        "",
        *ablation(results),
        "## Restoration (sequence 07, mean over snow, fog and rain)",
        "",
        "SSIM compares the images the LPR saw (restored, or the degraded ones without an LDR) with",
        "their clean twins; FSS is the mean cosine between their descriptors and the clean twins'.",
        "",
        *restoration(results),
        "",
        "## Every run",
        "",
        *every_run(results),
        "",
        "## Figures",
        "",
        "Recall@N on 07 under snow: Scan Context and the shipped ITDNet graphs; on the apollo",
        "twin under rain, the shipped graphs.",
        "",
        "![Recall@N, Scan Context](results/recall_at_n_07_snow_scancontext.png)",
        "![Recall@N, ITDNet](results/recall_at_n_07_snow_union.png)",
        "![Recall@N, ITDNet, apollo](results/recall_at_n_apollo_rain_union.png)",
        "",
        "Cosine similarity between restored-query and clean descriptors (07, snow): a bright",
        "diagonal is a restoration that keeps the place.",
        "",
        "![FSS matrix](results/fss_matrix_07_snow_union.png)",
        "",
        f"Protocol details as `itdnet eval` resolved them (one run): `{json.dumps(some['config'])}`.",
        "",
        # scripts/heldout_twin.sh's and scripts/sensors.sh's sections, from their runs
        # where they are there, else as the file has them.
        *(
            heldout_table.section(runs.parent / "heldout")
            or heldout_table.existing_section(before, heldout_table.HEADING)
        ),
        *(
            sensors_table.section(runs.parent / "sensors")
            or heldout_table.existing_section(before, sensors_table.HEADING)
        ),
    ]
    out.write_text("\n".join(lines).rstrip() + "\n")


if __name__ == "__main__":
    main()
