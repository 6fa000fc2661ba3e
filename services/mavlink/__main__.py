from services.mavlink.gateway import main

main()
