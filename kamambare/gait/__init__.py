"""The gait layer: the walk of fig. 6.2 as a sequence of stage objects, and the planner of a cycle.

A gait is a list of stages, each a small object that knows how to plan itself
from the robot's state at its start (:class:`GaitState`) and returns what it
planned (:class:`~kamambare.optimise.stage_result.StageResult`) and the state at its
end.  Two kinds, composed from the scenario's ``[[stages]]``:

* :class:`SupportStage` — two gripping legs carry the platform to a target
  horizontal position (the closed chain of :mod:`kamambare.mechanics.closed_chain`; the
  platform's height and tilt follow).  The measured mobility is 2, so two of
  the grounded legs' joints are independent (chosen by the conditioning of the
  dependent block along the stage), optimised by the thesis's method; the other
  joints are dependent: their currents and voltages follow from their motion
  and torques, and when one breaks its motor limits t_f is lengthened
  (figs. 6.22–6.23), each step recorded.  Legs in the air are locked.
* :class:`SwingStage` — one leg in the air moves its gripper to a target point
  (on the surface: a new grip; above it: a lift), q1..q3 active and q4 (the
  gripper roll) passive and locked (table 6.1).  At the target link 5 is normal
  to the surface (§6.4, item 1).  With ``lift_height`` > 0 a via-point at
  mid-time raises the gripper that far above the midpoint of its start and
  target, so it leaves and approaches the surface from above; a grip is left
  with a separate lift stage (the thesis's III (l=1), III (l=3)).  The grounded
  legs' holding torques are computed and their Joule loss reported apart.

A swing marked ``concurrent`` runs with the swing before it as one
:class:`~kamambare.gait.pair_swing.PairSwingStage` (two legs in the air at once, held by
the other two: the thesis's stages II and IV).  A scenario may give a ``[goal]`` instead
of stages: :mod:`kamambare.gait.generator` composes the walk (strokes across both
diagonals, grips, lifts; durations chosen by the objective) and the planner plans it as
any scenario; :mod:`kamambare.gait.examples` holds the shipped examples.

The time grid is the optimiser's (:mod:`kamambare.optimise.stage_result`); every stage
starts exactly where the previous one ended (its last q, at rest).  Since a
stage also *ends* at rest at a configuration its targets fix (``end_state``,
computed before any optimisation), the stages of a cycle are independent
problems once their starts are known: :func:`plan_cycle` plans them at once on
worker processes (:mod:`kamambare.parallel`), then checks that they join.

May import: ``kamambare.optimise``, ``kamambare.mechanics``, ``kamambare.robot``,
``kamambare.parallel``, ``kamambare.errors``, ``kamambare.progress``; only the command line builds on it.
"""

from .context import GaitState, GripperPlacer, WalkContext, initial_state, place_gripper  # noqa: F401
from .planner import build_walk, plan_cycle  # noqa: F401
from .stage import Stage  # noqa: F401
from .support import SupportStage  # noqa: F401
from .swing import SwingStage  # noqa: F401
