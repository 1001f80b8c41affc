"""Offline design: the paper's convergence conditions, the laws as transfer functions,
the learning ILC's design check, and the identification experiments' signals.

Pure computation on the parameter table (:mod:`firmware_model.params`) and the DBC: no
bus, no bench, no files.

- :mod:`host.design.ilc`: eq. 52's rho and sigma, eq. 53's plant estimate, the
  saturation bound;
- :mod:`host.design.laws_tf`: the feedback laws as discrete transfer functions;
- :mod:`host.design.learning`: the learning ILC's Q-filter and convergence check;
- :mod:`host.design.experiment`: excitation signals for identification.
"""
