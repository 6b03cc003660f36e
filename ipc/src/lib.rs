//! iceoryx2 glue (being written).
