"""The study: grids of ``udit fit`` runs (:mod:`.grid`, :mod:`.tuned`), the protocol that scores them
(:mod:`.report`), the statistics of their comparisons (:mod:`.stats`) and the published page
(:mod:`.publish`). It sits above the Lightning glue of :mod:`udit.training` and runs fits through it."""
