"""Evaluation of policies in the tracking task: the paper's metrics (E_rpe..E_oae, SR), jobs
that roll policies out and write results.json with per-episode motion files, tables in the
paper's layout, named suites, and a results service (eval.service). See docs/eval.md.

Layering: eval/ sits above sim/ and policy/, below the CLI (vaic/) and the viewer (web/).
"""
