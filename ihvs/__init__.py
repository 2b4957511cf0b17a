"""ihvs: box packing with a UR3e, an EPick vacuum gripper and two D405 cameras, steered by
ihVS-NVAE (in-hand-view-sensitive Newtonian VAE).

The same code runs the physical cell and the MuJoCo cell; a cell YAML chooses which.
"""

__version__ = "0.1.0"
