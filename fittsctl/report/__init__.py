"""What people look at: figures (``plotting``, with the styles and palette of ``plot_style``), the animation
of a run (``animation``), and the reproduction report (``reproduction``) with its sections on feedback
(``feedback``), planning variability (``planning``) and sensing (``sensing``).

May import every package but ``cli``.
"""
