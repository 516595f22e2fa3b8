"""Clutter families: the small and mid-size objects that clutter rules put on supports, floors and
walls (desk devices, tableware, shelf items, small decor, soft goods, floor items), one module a
family. simgen.catalog imports every module here, in name order, after the furniture families."""
