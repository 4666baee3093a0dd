"""Hardware abstraction layer: the only way the tree reaches a robot.

``base`` holds the interfaces; ``sim`` (pybullet) and ``naoqi`` (qi) are backends, each importing
its SDK lazily so that the rest of the program runs without it.
"""
