"""SwingRL on a rig: the trained controller outside its simulator (the top floor of the package).

``messages`` is the wire schema (what a rig sends and receives, with units, frames and timestamps), ``config``
the runtime's and the safety supervisor's settings (they travel in a bundle's ``controller.json``), ``bundle``
the exported controller (ONNX models + ``controller.json``), ``runtime`` the controller driven by time and
messages, ``supervisor`` the always-on safety layer between the policy and the robot, ``log`` the MCAP log of
every tick, ``transport`` the middleware (Zenoh), ``simrig`` the MuJoCo simulation playing the rig across a
process boundary, and ``trials`` the paper's Table IV run through the wire.
"""
