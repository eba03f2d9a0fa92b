"""The edge: everything that imports ``pxr`` (:mod:`.usd`) or ``OpenImageIO`` (:mod:`.oiio`).

Nothing below this layer imports these libraries.
"""
