"""Time-lapse frames -> stabilised camera -> tracked cone points, H(t) and z_ice(t).

Knows nothing of melt models or cone physics.
"""
