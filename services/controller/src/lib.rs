//! Motion controller of pipebot (paper section 4 and appendix B; DESIGN.md, Control).
//!
//! So far: [`lqr`], the phase-1 stabiliser design — the linear model of appendix B built from the
//! configuration and the pipe diameter, continuous and discrete algebraic Riccati solvers on
//! nalgebra, and the tuning report behind `pipebot tune lqr`.

pub mod lqr;
