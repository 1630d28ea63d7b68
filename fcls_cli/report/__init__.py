"""The HTML report, in two stages: ``data`` builds plain objects from logs,
``figures`` draws them (matplotlib, Agg), ``render`` fills the Jinja2 templates.
:func:`make_report` runs the stages and writes the outputs all or nothing."""

from __future__ import annotations

import base64
import csv
import io
import json
from pathlib import Path

from fcls_cli.errors import UsageError
from fcls_cli.log import check_output, write_files_atomically
from fcls_cli.metrics import MetricOptions


def make_report(paths, out_html, json_path=None, csv_path=None, baseline="none",
                options=None, title="", command="", thesis=None, force=False,
                generated_utc=None, figures_dir=None, baseline_given=False):
    """Build the report of ``paths`` and write the HTML (and JSON, CSV) atomically.

    Returns the :class:`fcls_cli.report.data.Report`.
    """
    options = options or MetricOptions()
    from fcls_cli.report import data, figures, render
    from fcls_cli.report.thesis import TABLES

    outputs = [Path(p) for p in (out_html, json_path, csv_path) if p]
    for p in outputs:
        check_output(p, force)
    if thesis is not None and thesis not in TABLES:
        raise UsageError(f"--thesis {thesis!r}: choose one of {', '.join(TABLES)}")
    rep = data.build_report(paths, baseline, options, title, command, generated_utc,
                            TABLES.get(thesis) if thesis else None,
                            baseline_given=baseline_given)
    figures.draw(rep)
    texts = {Path(out_html): render.render(rep)}
    if json_path:
        texts[Path(json_path)] = json.dumps(data.to_json(rep), indent=1, sort_keys=True)
    if csv_path:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=data.CSV_COLUMNS, lineterminator="\n")
        w.writeheader()
        w.writerows(data.to_csv_rows(rep))
        texts[Path(csv_path)] = buf.getvalue()
    blobs = {}
    dirs = []
    if figures_dir is not None:
        figures_dir = Path(figures_dir)
        if figures_dir.exists() and not figures_dir.is_dir():
            raise UsageError(f"{figures_dir}: not a directory")
        if not figures_dir.exists():
            dirs.append(figures_dir)  # a planned output: created with the figures
        for sc in rep.scenarios:
            for name, uri in sc.figures.items():
                blobs[figures_dir / f"scenario{sc.index}-{name}.png"] = base64.b64decode(
                    uri.split(",", 1)[1])
    write_files_atomically({**texts, **blobs}, dirs=dirs)
    return rep
