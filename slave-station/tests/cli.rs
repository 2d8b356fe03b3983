//! The `slave-station` binary's command line: help, the default configuration, and clear
//! errors. (Having an integration test here also makes `cargo test` build the binary, which
//! the station integration tests in `tests/` run.)

use cli_checks::Station;

const SLAVE: Station = Station::new(env!("CARGO_BIN_EXE_slave-station"));

#[test]
fn help_lists_the_station_and_zenoh_flags() {
    SLAVE.assert_help_lists(&[]);
}

#[test]
fn default_config_prints_and_typos_are_rejected() {
    SLAVE.assert_default_config_loads_and_typos_fail();
}
