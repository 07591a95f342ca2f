//! The QEMU mps2-an386 board's peripherals and panic handler, shared by the board image
//! (`main.rs`) and the measuring images (`bin/cost.rs`, `bin/stamps.rs`).
#![no_std]

pub mod cmsdk;
pub mod measure;

use cortex_m_semihosting::{debug, hprintln};

/// Reports the panic on the semihosting console and ends QEMU with a failure status.
#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    hprintln!("groundenc-board-qemu: {}", info);
    debug::exit(debug::EXIT_FAILURE);
    loop {}
}
