//! Plots of the tradeoff report (being written).
