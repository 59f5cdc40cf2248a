"""fake_robot: a KST-protocol-compatible simulator of the KUKA LBR iiwa 7 R800.

A TCP server (:mod:`fake_robot.server`) that answers the KUKA Sunrise Toolbox 1.7 LTS protocol
with the codec of :mod:`kstpy.protocol`, backed by a simulated arm (:mod:`fake_robot.arm`,
:mod:`fake_robot.dynamics`, :mod:`fake_robot.patient`). :mod:`fake_robot.motion` turns the KST
modes into joint set-points, :mod:`fake_robot.clock` advances the physics in real time or in
lockstep with the servo samples, and :mod:`fake_robot.cli` is the ``kst-fake-robot`` program.
"""
