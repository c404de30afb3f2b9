//! Paper-style reporting: aggregate statistics with bootstrap confidence intervals, the
//! distraction table, learning-curve plots, and the sweep that produces the runs.

pub mod plot;
pub mod run_plot;
pub mod state;
pub mod stats;
pub mod sweep;
pub mod table;
