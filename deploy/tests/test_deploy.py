"""The monitoring files of deploy/ against the schemas of the tools that read them: the
dashboard through Grafana's own dashboard model (grafana-foundation-sdk, generated from
Grafana's schema), every PromQL expression through a PromQL parser. That the metrics they
name exist on /metrics is tests/server.rs's check, against the real server."""

import importlib
import json
from pathlib import Path

import promql_parser
import yaml
from grafana_foundation_sdk.cog.encoder import JSONEncoder
from grafana_foundation_sdk.models.dashboard import Dashboard

DEPLOY = Path(__file__).resolve().parents[1]
DASHBOARD = json.loads((DEPLOY / "grafana/itdnet.json").read_text())
RULES = yaml.safe_load((DEPLOY / "prometheus/alerts.yml").read_text())
# Grafana's interval variable, as Grafana substitutes it before PromQL sees the query.
GRAFANA_VARIABLES = {"$__rate_interval": "1m"}


def differences(written, read, path=""):
    """Where `read` (the model's round trip of `written`) lost or changed what was written."""
    if isinstance(written, dict):
        for key, value in written.items():
            if key not in read:
                yield f"{path}/{key} is not in Grafana's schema"
            else:
                yield from differences(value, read[key], f"{path}/{key}")
    elif isinstance(written, list):
        if len(written) != len(read):
            yield f"{path}: {len(written)} items read as {len(read)}"
        for i, (a, b) in enumerate(zip(written, read, strict=False)):
            yield from differences(a, b, f"{path}[{i}]")
    elif written != read:
        yield f"{path}: {written!r} read as {read!r}"


def test_the_dashboard_reads_back_whole_through_grafanas_dashboard_model():
    model = Dashboard.from_json(DASHBOARD)
    read = json.loads(json.dumps(model, cls=JSONEncoder))
    assert list(differences(DASHBOARD, read)) == []
    assert model.uid and model.title and model.schema_version >= 36


def test_every_panel_is_a_grafana_panel_type_on_a_24_column_grid_without_overlap():
    taken = set()
    for panel in DASHBOARD["panels"]:
        importlib.import_module(
            f"grafana_foundation_sdk.models.{panel['type']}"
        )  # a known type
        grid = panel["gridPos"]
        assert grid["x"] + grid["w"] <= 24, panel["title"]
        cells = {
            (grid["x"] + dx, grid["y"] + dy)
            for dx in range(grid["w"])
            for dy in range(grid["h"])
        }
        assert not cells & taken, f"{panel['title']} overlaps another panel"
        taken |= cells
        assert panel["targets"] and all(
            t["datasource"]["uid"] == "${datasource}" for t in panel["targets"]
        )


def test_every_expression_is_valid_promql():
    expressions = [t["expr"] for p in DASHBOARD["panels"] for t in p["targets"]]
    expressions += [r["expr"] for g in RULES["groups"] for r in g["rules"]]
    for expression in expressions:
        for variable, value in GRAFANA_VARIABLES.items():
            expression = expression.replace(variable, value)
        promql_parser.parse(expression)  # raises on a syntax error


def test_every_alert_rule_has_a_duration_a_severity_and_a_summary():
    rules = [r for g in RULES["groups"] for r in g["rules"]]
    assert {r["alert"] for r in rules} >= {
        "ItdnetQueryLatencyOverBudget",
        "ItdnetMatchRatioCollapse",
        "ItdnetOverloaded",
        "ItdnetDiskSpaceLow",
    }
    for rule in rules:
        promql_parser.parse_duration(rule["for"])
        assert rule["labels"]["severity"] in {"page", "ticket"}, rule["alert"]
        assert rule["annotations"]["summary"], rule["alert"]


def test_the_compose_file_runs_the_image_make_image_builds_with_its_volume_and_health_check():
    compose = yaml.safe_load((DEPLOY / "compose.yaml").read_text())
    service = compose["services"]["itdnet"]
    dockerfile = (DEPLOY.parent / "Dockerfile").read_text()
    image_script = (DEPLOY.parent / "scripts/image.sh").read_text()
    assert (
        service["image"] == "localhost/itdnet:latest"
        and "IMAGE=${IMAGE:-itdnet}" in image_script
    )
    volume, mount = service["volumes"][0].split(":")
    assert volume in compose["volumes"] and f'VOLUME ["{mount}"]' in dockerfile
    assert service["healthcheck"]["test"][-1] == "http://127.0.0.1:8080/readyz"
    assert "curl -fsS http://127.0.0.1:8080/readyz" in dockerfile
    assert service["ports"] == ["127.0.0.1:8080:8080"]  # loopback only
    assert "EXPOSE 8080" in dockerfile
    # The limits the image's scripts found this machine lets a container set.
    assert (
        service["ulimits"]["nproc"] == 4096
        and "nproc=4096:4096"
        in (DEPLOY.parent / "scripts/podman_limits.sh").read_text()
    )
