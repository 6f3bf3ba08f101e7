"""Figures written as PNG files without a screen (matplotlib's Agg backend)."""

import os


def subplots(*args, **kwargs):
    """``matplotlib.pyplot.subplots`` on the Agg backend: (figure, axes)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt.subplots(*args, **kwargs)


def save_figure(fig, path, dpi=110):
    """Grid on every axis and a legend on those with labelled lines, then write ``fig`` to
    ``path`` (PNG; its directory is made if needed) and close it."""
    import matplotlib.pyplot as plt
    for ax in fig.axes:
        ax.grid(alpha=0.3, which='both')
        if ax.get_legend_handles_labels()[0]:      # an empty panel gets no legend
            ax.legend(fontsize=7)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
