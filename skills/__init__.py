"""Skill data and the paper's studies, on top of ``models`` (the only package of ours it uses).

    skills/lasa.py        LASA handwriting on the sphere S^2 (``load_shape``, ``PAPER_SHAPES``)
    skills/rlasa.py       R-LASA: the LASA shapes on S^3 (quaternions) and SPD(2) matrices
    skills/demoset.py     what the loaders share: DemoSet, Log-map velocities, quaternion signs
    skills/preprocess.py  recorded poses -> training demonstrations (the trainer, make_shipped)
    skills/teacher.py     the scripted teacher of the shipped grasp and draw skills
    skills/metrics.py     DTWD, velocity MSE, reproductions, stability (docs/metrics.md)
    skills/evaluate.py    one trained model on one LASA skill: training and its metrics
    skills/study.py       the LASA and R-LASA studies as a library call (``rsds eval lasa``,
                          ``rsds eval rlasa``: apps/eval.py); skills/benchmarks.py their data
    skills/figures_rlasa.py  the R-LASA figures (Log coordinates, frames, ellipses)
    skills/report.py      the study's results.csv and results.md
    skills/figures.py     the study's figures (paper figures 3 to 6)
    skills/pool.py        the study's worker processes, which die with it

``import skills`` is light: each module is imported where it is used.
"""
