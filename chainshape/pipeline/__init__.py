"""The lab pipeline on top of the science: calibration -> simulator input (:mod:`~.feed`),
simulation -> synthetic stacks (:mod:`~.render`), measured vs model shapes (:mod:`~.compare`),
parameter sweeps (:mod:`~.sweep`), the HTML report (:mod:`~.report`), the end-to-end demo
(:mod:`~.demo`), and the one reader of other commands' output folders (:mod:`~.records`).

Import the modules themselves (``from chainshape.pipeline.feed import feed``); this package
re-exports nothing, so importing one stage does not import the others.
"""
