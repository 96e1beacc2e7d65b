"""Data: expert demonstrations (generated, cached) and the labelled / unlabelled protocol methods train on."""
