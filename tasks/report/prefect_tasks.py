"""Prefect wrapper: publish a validation report as Prefect artifacts (Markdown + Table 4 table)."""

from __future__ import annotations

import json
import re
from pathlib import Path

from prefect import task
from prefect.artifacts import create_markdown_artifact, create_table_artifact

from tasks.report.render import TABLE4_KEYS, report_markdown


def artifact_key(order_id: str, kind: str = "report") -> str:
    """Prefect artifact keys allow lowercase letters, digits and dashes only."""
    slug = re.sub(r"[^a-z0-9-]+", "-", order_id.lower()).strip("-") or "order"
    return f"order-{slug}-{kind}"


@task(name="publish-report")
def publish_report_task(report_json: str, order_id: str) -> dict[str, str]:
    doc = json.loads(Path(report_json).read_text())
    md = report_markdown(doc) + f"\nFull report: `{Path(report_json).with_name('report.html')}`\n"
    create_markdown_artifact(key=artifact_key(order_id), markdown=md,
                             description=f"validation report of order {order_id}")
    rows = [{k: r.get(k) for k in ("label", "kind", *TABLE4_KEYS)} for r in doc["table4"]]
    create_table_artifact(key=artifact_key(order_id, "table4"), table=rows,
                          description=f"statistics of reference, candidates and equivalents of order {order_id}")
    return {"markdown": artifact_key(order_id), "table": artifact_key(order_id, "table4")}
