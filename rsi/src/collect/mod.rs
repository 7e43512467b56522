//! Collection of validated expert demonstrations (`embodirsi collect`): attempts in
//! parallel with thread-count-independent results, the attempt log, and the accepted
//! ones replayed through the recorder into a LeRobot dataset.

pub mod attempts;
pub mod run;
