"""Analyses over co-simulations: the coupling stability of the fixed-step masters
(``stability``), the convergence tables (``convergence``), the controller comparison
(``compare``)."""
