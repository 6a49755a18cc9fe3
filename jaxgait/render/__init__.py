"""Pictures and animations of motions and results (optional extra: matplotlib, imageio).

Install with ``pip install 'jaxgait[render]'``. The core library never imports this package.
Every picture is a pure function returning pixels (``render_*``) or a matplotlib Figure
(``plot_*``), with a thin ``save_*`` twin that writes it atomically.
"""

from ._animation import mp4_writer as mp4_writer
from ._animation import render_frames as render_frames
from ._animation import save_animation as save_animation
from ._figures import joint_steps as joint_steps
from ._figures import plot_speed_vs_interp as plot_speed_vs_interp
from ._figures import plot_steps_comparison as plot_steps_comparison
from ._figures import save_figure as save_figure
from ._figures import save_speed_vs_interp as save_speed_vs_interp
from ._figures import save_steps_comparison as save_steps_comparison
from ._plots import plot_joint_curves as plot_joint_curves
from ._plots import save_joint_curves as save_joint_curves
from ._stick import StickFigure as StickFigure
from ._stick import plot_strips as plot_strips
from ._stick import render_strip as render_strip
from ._stick import save_strip as save_strip
from ._stick import stick_figure as stick_figure
