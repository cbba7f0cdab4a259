/* acouman generated code: shared declarations. Do not edit; run `acouman codegen`. */
#ifndef ACOUMAN_COMMON_H
#define ACOUMAN_COMMON_H
#ifndef casadi_real
#define casadi_real double
#endif
#ifndef casadi_int
#define casadi_int long long int
#endif
typedef casadi_real acouman_real;
#define ACOUMAN_CONVERGED 0
#define ACOUMAN_STATIONARY 1
#define ACOUMAN_SMALL_STEP 2
#define ACOUMAN_MAX_ITERATIONS 3
#define ACOUMAN_BAD_WORKSPACE (-1)
#define ACOUMAN_NOT_POSITIVE_DEFINITE (-2)
#define ACOUMAN_UNREACHABLE (-3)
#define ACOUMAN_NOT_FINITE (-4)
#define ACOUMAN_COINCIDENT (-5)
#define ACOUMAN_OUT_OF_RANGE (-6)
#endif
