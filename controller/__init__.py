"""SMC3, DVMPC1 and DVMPC2 position control of the pneumatic cylinder (Section 3).

The Plant protocol and its FMU / in-process backends (:mod:`controller.plant`), the
sensor layer, the controllers, the Section 4 references and metrics and the
``pneumatic-servo`` command line. See docs/controllers.md.
"""
