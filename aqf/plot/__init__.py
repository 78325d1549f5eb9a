"""The thermometry plot of the paper's Fig. 1, for the library and the service alike.

::

    import aqf, aqf.plot
    est = aqf.estimate(model, fit.theta, z, start=start)
    data = aqf.plot.plot_data_from_estimate(est, z, start=start, interval_minutes=5.0,
                                            theta=fit.theta, std_errors=fit.std_errors)
    open("subject.png", "wb").write(aqf.plot.render_png(data, 800, 400))

The measurements are dots, missing samples a grey shading, artefacts crosses; the fitted
curve (smoothed where the result has one, else filtered), the daily mean with its 95 %
band (+- 1.96 standard deviations), the acrophase as a dashed line on each day; the
x axis is the local clock; theta, the daily mean, the rhythm and warnings are the caption.
"""

from .cohort import distribution_figure, render_distributions_png, render_distributions_svg
from .data import PlotData, caption_lines, plot_data, plot_data_from_estimate, plot_data_from_result
from .render import MAX_PX, MIN_PX, check_size, figure, figure_bytes, render_png, render_svg
from .style import STYLE, PlotStyle

__all__ = [
    "MAX_PX",
    "MIN_PX",
    "PlotData",
    "PlotStyle",
    "STYLE",
    "caption_lines",
    "check_size",
    "distribution_figure",
    "figure",
    "figure_bytes",
    "plot_data",
    "plot_data_from_estimate",
    "plot_data_from_result",
    "render_distributions_png",
    "render_distributions_svg",
    "render_png",
    "render_svg",
]
