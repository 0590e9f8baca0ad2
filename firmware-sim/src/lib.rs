//! slcf firmware application: the frame loop over a byte link, shared by the host simulator and
//! the cross builds. (Under construction.)
#![no_std]
