"""How closely the tests hold numbers computed on another machine (docs/architecture.md, "Tests").

numpy's OpenBLAS picks its kernels by CPU (``OPENBLAS_CORETYPE`` forces one), and each kernel
sums in its own order, so a value that went through BLAS, LAPACK, scikit-learn or a solver
differs in its last bits from one machine to the next. Bit for bit is a promise within one
machine: the same computation run twice there (a refit with the same seed, a saved model
against the loaded one, jobs 1 against jobs 2, a batch against its members alone). A value
written on another machine (the files in tests/data) is held with these tolerances instead.
"""

from __future__ import annotations

#: Relative tolerance for one pass of BLAS arithmetic done on another CPU, e.g. an MLP's
#: predictions from its stored weights: the kernels differ by a few ulp (1 ulp, 1e-16, measured
#: on an AVX-512 machine against the Haswell-class one that wrote tests/data).
ACROSS_CPUS = 1e-12

#: Relative tolerance for a model fitted again on another CPU: L-BFGS's hundreds of steps
#: carry each step's rounding into the next, so the fitted network's predictions move more
#: than one pass does (measured 5.8e-13 on AVX-512, 1.2e-12 with OPENBLAS_CORETYPE=Sandybridge).
#: A different estimator (other layers, penalty or rows) moves them by far more than this.
REFIT_ACROSS_CPUS = 1e-9
