//! master-station binary.

fn main() {
    eprintln!("master-station: not yet implemented (see issue 3)");
    std::process::exit(2);
}
