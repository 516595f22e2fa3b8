"""simgen: synthetic indoor RGB-D scenes with repeated furniture, for object ReID and localization.

Importing the package is cheap: GL, pybullet and torch are imported only inside the modules that
need them.
"""

__version__ = "0.1.0"
