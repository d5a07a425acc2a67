//! Prints the controller's URScript program for an RTDE input register base (default 24):
//!
//!     cargo run -p shapeservo-edge-robot --example urscript -- 30 > shapeservo_speedl.script
//!
//! The driver's `input_register_base` must be the same number.

use shapeservo_edge_robot::rtde::urscript::{speedl_program, ProgramSettings};

fn main() -> std::process::ExitCode {
    let base = match std::env::args().nth(1).map(|a| a.parse::<usize>()) {
        None => shapeservo_edge_robot::config::DEFAULT_INPUT_REGISTER_BASE,
        Some(Ok(base)) => base,
        Some(Err(e)) => {
            eprintln!("the register base must be a number: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    match speedl_program(&ProgramSettings { input_register_base: base, ..ProgramSettings::default() }) {
        Ok(program) => {
            print!("{program}");
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("{e}");
            std::process::ExitCode::FAILURE
        }
    }
}
