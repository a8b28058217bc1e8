from chainshape.cli import main

raise SystemExit(main())
