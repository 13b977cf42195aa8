from tdrp_cli.cli.app import main

main()
