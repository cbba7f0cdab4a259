"""Code generation for the real-time path (``acouman codegen``): describe, validate, generate,
build, load and compare the CasADi problems as C. The stages are built on
:meth:`acouman.problems.Criterion.point_function`, the unit each criterion contributes."""
