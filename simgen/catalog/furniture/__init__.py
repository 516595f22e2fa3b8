"""Furniture families: the room-scale models that furniture rules place (seating, tables, beds,
storage, devices, decor), one module a family. simgen.catalog imports every module here, in name
order, before the clutter families."""
