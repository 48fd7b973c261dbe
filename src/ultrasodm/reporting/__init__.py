"""Tables and figures of the report (reports/tables/, reports/figures/) and the rule functions.

- ``variants``: row order, display names and colours (from the config's variant entries);
- ``collect``: reading per-scan metric tables and training stats of every (variant, seed) run;
- ``tables``: mean (SD) over seeds, best bold, CSV / Markdown / LaTeX / HTML;
- ``figures``: ablation bars with seed spread, training curves;
- ``trajectories``: the paper's 3-D trajectory comparison;
- ``safety_loop``: the HITL safety loop on one test scan (uncertainty, gate, saliency, prompt);
- ``jobs``: one function per rule of rules/report.smk.
"""
